"""Constants shared by the layers: units, the package's names, the input roles."""

NS_PER_S = 1_000_000_000
STANDARD_GRAVITY_MPS2 = 9.80665

PACKAGE = 'riss_kfpci'
NODE_NAME = 'riss_kfpci_node'

# The input roles (the node's subscriptions, the topics read from a bag); the tie order of
# samples with equal stamps is samples.TIE_RANK's (the IMU temperature first).
INPUT_ROLES = ('imu', 'speed', 'gps_fix', 'gps_vel', 'temperature')
