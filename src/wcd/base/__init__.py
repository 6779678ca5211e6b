"""The base layer: helpers that every other layer may use and that depend on nothing in WCD.

- `wcd.base.seeds`: stable seeds derived from tuples of ints and strings.
- `wcd.base.atomic`: one atomic file writer (temp file, fsync, rename, fsync of the folder).
- `wcd.base.jsonable`: values to plain JSON (string keys, lists, finite floats or None).
- `wcd.base.stats`: success-rate intervals, paired differences, bootstrap, rank correlation.
- `wcd.base.keyframes`: which frames of an executed chunk the imagined latent frames stand for.

Only the standard library and numpy are imported here (no torch, no simulator), so that the
robot-side client and the analyses stay light.
"""
