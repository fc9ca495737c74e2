"""The fit stage (paper section 3.1): the generic base mesh fitted to a range scan, then displaced."""
