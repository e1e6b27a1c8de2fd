# The 1979 loop exactly: ideal PD u1 = Kg (theta + Td theta'), R3 neglected (eq. (4)-(5)),
# Kg = 356 V/rad, Td = 0.1 s: the 3-state system of eqs. (14)-(16).
/**:
  ros__parameters:
    scenario: paper
    duration: 5.0
    derivative: ideal_pd
    integral_form: r3_neglected
    kg: 356.0
    td: 0.1
    # plant
    initial_theta: 0.008726646259971648   # [rad] = 0.5 deg
