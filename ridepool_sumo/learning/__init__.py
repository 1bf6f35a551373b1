"""Offline learning of spatiotemporal values V(t, z) from simulator logs (paper section 3.3.1)."""
