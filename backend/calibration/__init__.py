"""Station-side sensor calibration: our fits as the vehicle's parameters, and back (issue 12)."""
