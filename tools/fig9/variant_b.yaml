# Fig. 9 variant (b): VO + IMU (+ altimeter). Only the two modules the figure needs run.
graph:
  modules: [stereo_vo, state_estimator]
state_estimator:
  use_imu: true
  use_gps: false
  use_altimeter: true
  gps_period_s: 5          # 0.2 Hz (used only with use_gps)
