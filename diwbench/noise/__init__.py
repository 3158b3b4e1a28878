"""Flow-noise model for DIW: an order-3 linear-predictive (Burg) model of measured bead widths."""
