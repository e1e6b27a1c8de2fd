# The default loop holding zero from rest.
/**:
  ros__parameters:
    scenario: default
