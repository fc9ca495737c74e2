"""Triangle-mesh geometry: Loop subdivision with sharp edges, the base face mesh, spatial queries."""
