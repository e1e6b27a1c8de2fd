# 0.5 deg and 20 deg/s at switch-on (Wang 1979, conclusion (2): x2 = 3.5).
/**:
  ros__parameters:
    scenario: fast_start
    duration: 5.0
    # plant
    initial_theta: 0.008726646259971648   # [rad] = 0.5 deg
    initial_omega: 0.3490658503988659     # [rad/s] = 20 deg/s
