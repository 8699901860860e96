# riss_kfpci_node beside a typical driver stack (launch/riss_kfpci.launch.py uses this file).
#   GPS: ublox_gps (fix, fix_velocity as TwistWithCovarianceStamped, ENU) or
#        nmea_navsat_driver (fix, vel as TwistStamped: set gps_vel_topic and gps_vel_msg_type);
#        without a velocity topic the heading and velocity come from the fixes.
#   IMU: any driver publishing sensor_msgs/Imu on imu/data (microstrain, xsens, phidgets, ...);
#        the mount comes from TF (base_link <- the IMU's frame), else from gravity in
#        linear_acceleration; set imu_mount_*_deg when neither tells it.
#   Wheel odometry: nav_msgs/Odometry on odom (diff_drive_controller and the like), forward
#        speed twist.twist.linear.x (negative reversing), publishing TF odom -> base_link.
# All names are relative: ros2 launch ... namespace:=car1 moves them under /car1.
# Only what differs from the defaults (riss_kfpci/params.yaml) is here.
riss_kfpci_node:
  ros__parameters:
    imu_topic: 'imu/data'
    speed_topic: 'odom'
    speed_msg_type: 'Odometry'
    gps_fix_topic: 'fix'
    gps_vel_topic: 'fix_velocity'
    gps_vel_msg_type: 'TwistWithCovarianceStamped'
    # TF: map -> odom (the wheel odometry publishes odom -> base_link).
    publish_tf: true
    odom_frame_id: 'odom'
    # Sensors of unknown grade: the MEMS defaults; a robot at walking speed gets its heading
    # from the track once it has driven heading_init_min_distance_m.
    heading_init_min_distance_m: 10.0
