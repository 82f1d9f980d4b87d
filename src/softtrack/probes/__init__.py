"""Physical probes of the soil model (report sections 10.1 and 12.6)."""
