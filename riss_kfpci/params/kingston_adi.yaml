# Engine parameters for the NavINST Kingston 2008-06-23 drive with the seeded ADI MEMS gyro
# error profile (riss_kfpci_import_navinst --gyro-errors adi). Flat EngineConfig keys.
#
# odo_lag_s: the CarChip OBD speed leads the GPS velocity by about 0.25 s (cross-correlation of
#   the OBD speed with the BESTGPSVEL horizontal speed, inputs only, no reference used).
# The gyro keeps the MEMS defaults of EngineConfig (bias Gauss-Markov 0.03 deg/s, 300 s;
#   white noise 3 deg/sqrt(h)).
odo_lag_s: -0.25
