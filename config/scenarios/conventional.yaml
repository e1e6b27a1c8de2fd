# The conventional gain allocation (Wang 1979, section III): the amplifier holds the loop gain,
# the corrections have static gain 1.  Expected: the amplifier saturates and the loop diverges.
/**:
  ros__parameters:
    scenario: conventional
    duration: 10.0
    allocation: conventional
    # plant
    initial_theta: 0.008726646259971648   # [rad] = 0.5 deg
