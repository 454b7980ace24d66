"""What the grid readers and the mesh writer accept: limits stated once.

:mod:`.grid_io` enforces the reading limits before it allocates anything a file's header or
member declarations ask for, and refuses with one line naming the file, the field and the limit;
the wiring (``lasersurf fit``) checks the mesh size before any fitting work. The values leave a
wide margin over real data (the Stanford range grids are ~500 x 500; a turntable scan of 3200
steps with two lasers and 1280 rows is 8.2 M samples) while bounding memory: a grid of the
largest size holds 384 MB of points.
"""

from __future__ import annotations

MAX_GRID_SAMPLES = 16_000_000
"""Rows x columns of a grid (and vertices of a range-grid PLY)."""

MAX_COUNT_DIGITS = 18
"""Digits of a count in a PLY header (``element vertex N``, ``obj_info num_rows N``): an int64."""

MAX_PLY_HEADER = 1 << 20
"""Bytes of a PLY header."""

MAX_ASCII_TOKEN = 64
"""Characters of one value of an ASCII PLY body (``repr`` of a float has at most 24)."""

MAX_ASCII_VALUE_BYTES = 2 * MAX_ASCII_TOKEN
"""Bytes per declared value, separators included, that an ASCII PLY body may average."""

MAX_DEFLATE_RATIO = 1100
"""Deflate cannot compress better than about 1032:1; a ``.npz`` member claiming more is lying."""

MAX_UNITS_CHARS = 64
"""Characters of a grid's ``units``."""

MAX_COORDINATE = 1e12
"""Largest magnitude of a sample coordinate, grid units (1e12 mm is a million km)."""

MIN_EXTENT = 1e-12
"""Smallest bounding-box diagonal of the valid samples, grid units (a picometre in metres)."""

MIN_RELATIVE_EXTENT = 1e-9
"""Smallest extent relative to the largest coordinate: float64's 16 digits keep 7 for the shape."""

MAX_MESH_VERTICES = 16_000_000
"""Vertices of a tessellated mesh (``--mesh-step``): ~1.2 GB of vertices and triangles."""
