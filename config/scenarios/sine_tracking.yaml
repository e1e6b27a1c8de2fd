# Tracking: a 0.1 deg, 0.5 Hz sine from a loop at rest (Han 1999 figures on /reference).
/**:
  ros__parameters:
    scenario: sine_tracking
    duration: 6.0
    # reference
    profile: sine
    amplitude: 0.0017453292519943296      # [rad] = 0.1 deg
    frequency: 0.5                        # [Hz]
    tracking_period: 1.0                  # [s] half period: the sine is its own odd extension
