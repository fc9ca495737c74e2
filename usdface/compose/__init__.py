"""The root layer: ``usdface compose`` writes the layer that composes the stage layers of an asset."""
