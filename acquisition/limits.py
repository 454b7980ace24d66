"""What a session reader accepts: the limits of a journal, its documents and its frames.

Each limit is stated here once and enforced where the bytes are read (:mod:`.documents` parses
a line, :mod:`.session` opens the journal and the frames); a refusal is one line naming the file,
the field and the limit. The values leave a wide margin over what the recorder writes (one line
of a 960 x 1280 scan's start document is ~3 kB, an event ~450 bytes, a scan of 3200 steps with
a background and four lasers 16 000 events, ~7 MB) while bounding the memory and time a
tampered or damaged session can cost. The plan's own limits (steps per revolution 1..3200, a step
angle of at least 360 / 3200 deg) are in :mod:`.plan`.
"""

from __future__ import annotations

MAX_JOURNAL_BYTES = 64 << 20
"""``session.jsonl`` size, bytes: eight full passes of the largest plan, resumes included."""

MAX_LINE_BYTES = 1 << 20
"""One document line, bytes (a torn last line too)."""

MAX_JSON_DEPTH = 32
"""Nesting of arrays and objects in one line (the recorder writes at most 6)."""

MAX_NUMBER_CHARS = 40
"""Characters of one JSON number (a float's repr has at most 24; an int64 20 digits)."""

MAX_FRAME_SIDE = 10_000
"""Width and height of a frame, pixels (as the camera configuration allows)."""

MAX_FRAME_PIXELS = 50_000_000
"""Pixels of a frame (a 50 MP camera; decoded, 150 MB)."""

PNG_SLACK_BYTES = 1 << 20
"""Bytes a frame's PNG file may hold beyond its pixels stored uncompressed (chunks, metadata)."""


def max_png_bytes(width: int, height: int) -> int:
    """Largest PNG file of a (height, width, 3) 8-bit frame: raw rows with their filter bytes,
    deflate's stored-block overhead (5 bytes per 64 KiB, ~0.01 %, taken as 1 %) and the slack."""
    raw = height * (3 * width + 1)
    return raw + raw // 100 + PNG_SLACK_BYTES
