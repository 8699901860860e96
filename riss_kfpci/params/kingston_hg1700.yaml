# Engine parameters for the NavINST Kingston 2008-06-23 drive with its own gyro (Honeywell
# HG1700-class tactical IMU, denoised to 10 Hz), as imported by riss_kfpci_import_navinst
# --gyro-errors none. Flat EngineConfig keys; SI units, radians.
#
# odo_lag_s: the CarChip OBD speed leads the GPS velocity by about 0.25 s (cross-correlation of
#   the OBD speed with the BESTGPSVEL horizontal speed, inputs only, no reference used).
# Gyro bias: a tactical gyro's bias is stable, so the Gauss-Markov model is tighter and slower
#   than the MEMS defaults (0.01 deg/s, 600 s instead of 0.03 deg/s, 300 s).
odo_lag_s: -0.25
gyro_bias_std_radps: 1.7453e-4
gyro_bias_corr_time_s: 600.0
