# 0.5 deg switch-on misalignment, table at rest (Wang 1979, section V).
/**:
  ros__parameters:
    scenario: large_step
    duration: 5.0
    # plant
    initial_theta: 0.008726646259971648   # [rad] = 0.5 deg
    initial_omega: 0.0
