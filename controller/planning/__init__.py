"""Off-line planning (paper §3.2): potential-field path, Bézier smoothing, time law, reference."""
