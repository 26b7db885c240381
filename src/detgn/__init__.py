"""detgn: uncertainty-aware 3D human motion forecasting (DE-TGN and beyond)."""

__version__ = "0.1.0"
