"""Small challenge policies the AIC bridge tests load by dotted name (like a participant's package)."""
