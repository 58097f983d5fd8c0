"""Console entry points of ftc_core (ftc-sim, ftc-calibrate, ftc-design, ...)."""
