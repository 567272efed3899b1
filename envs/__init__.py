"""Gymnasium environments over :class:`jamgym.Segment` (see issue: JamSegment-v0)."""
