# servo_ros default loop: ROS 2 parameter file (ros__parameters), read by every node and by
# the offline tools.  Later files (a scenario, your overrides) override values given here.
#
# Every value is under /** on purpose: rcl gives a node's own section (plant:, /**/plant:)
# precedence over /** and over -p, whatever the order of the files, so a value set here in a
# node section could not be overridden by `-p` or by a later /** file.  Each node declares the
# parameters it reads and ignores the others.  Override per node in your own file with
# /**/<node>: (any namespace) or <namespace>/<node>:.
#
# kg, lead_a and lead_t are the output of
#   servo-ros design --crossover 35 --phase-margin 65 --stages 5
# (integral-first allocation, 5 identical Tustin stages, h = 1 ms); a test checks that they
# equal the design for design_crossover / design_phase_margin below.
/**:
  ros__parameters:
    sample_period: 0.001          # [s]
    mode: lockstep                # lockstep | realtime
    duration: 5.0                 # [s] sim time (lockstep) or wall time (realtime)
    scenario: default
    # plant (Wang 1979 eq. (2)-(3))
    km_over_j: 0.46               # [rad/(s^2 V)]
    drive_limit: 6.0              # [V] power stage
    # controller chain (Wang 1979 Fig. 1)
    allocation: integral_first    # integral_first | conventional
    kg: 362.7371491428448   # [V/rad]
    amplifier_limit: 10.0         # [V]
    derivative: lead              # lead | ideal_pd
    td: 0.1                       # [s] ideal PD only
    lead_a: 1.6782004539342277   # [-]
    lead_t: 0.02205515115367851   # [s]
    lead_stages: 5
    integral_gain: 200.0          # [V/V]
    tau_zero: 0.22                # [s] R2C
    tau_pole: 22.0                # [s]
    integral_clamp: 6.0           # [V]
    integral_form: full           # full | r3_neglected
    discretization: tustin        # tustin | zoh
    prewarp_frequency: 35.0       # [rad/s] = design crossover
    computation_delay: false
    design_crossover: 35.0        # [rad/s]
    design_phase_margin: 65.0     # [deg]
    # -- plant
    initial_theta: 0.0            # [rad]
    initial_omega: 0.0            # [rad/s]
    watchdog_timeout: 0.5         # [s] wall time (a shared 2-core VM stalls for up to ~0.3 s)
    # -- controller
    stale_timeout: 0.5            # [s] wall time
    # -- reference
    profile: hold
    offset: 0.0                   # [rad]
    tracking_eps_r: 0.01
    tracking_period: 2.0          # [s]
    # -- monitor
    lyapunov: eq26                # eq26 | lyapunov_eq
    region_directions: 4000
    # -- recorder
    bag_path: ''
    chunk_size: 1048576           # [B]
    chunk_interval: 1.0           # [s]

# Tolerances of the hardware as built (issue 14), read only by `servo-ros robust`: a section for
# a node named robust, which never runs, so rcl and every node ignore it (they run the nominal
# loop above).  Each entry: tolerance (+-relative) or range [lo, hi], optional nominal (default:
# the value above), distribution uniform (default) or normal with sigma [parameter unit].
robust:
  ros__parameters:
    km_over_j: {tolerance: 0.2}       # torque constant and inertia
    drive_limit: {tolerance: 0.1}     # power stage
    kg: {tolerance: 0.05}             # sensor and signal amplifier
    integral_gain: {tolerance: 0.05}  # resistors ...
    tau_zero: {tolerance: 0.05}       # ... and capacitors of the integral correction
    tau_pole: {tolerance: 0.05}
