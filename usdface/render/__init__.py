"""usdface.render."""
