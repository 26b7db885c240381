"""Uncertainty boundaries from forecast samples: joint ellipsoids and segment tubes (paper Sec. IV)."""
