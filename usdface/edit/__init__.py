"""Edits made in a DCC tool (Blender) layered back over usdface's layers as sparse overs."""
