"""Tracked points (mocap markers, face-landmark trackers) to MPEG-4 FAP frames.

The pipeline follows docs/TRACKING.md: estimate the rigid head motion of every frame relative to a
neutral frame (:mod:`.headmotion`), undo it, and turn the feature points' remaining
displacements into FAPs measured in the performer's own FAPU (:mod:`.faps_from_points`).
:mod:`.sources` reads C3D, MediaPipe and OpenFace tracks into one :class:`~.sources.Track`
shape and :mod:`.pipeline` ties the steps together.
"""

from __future__ import annotations
