"""Settings of the ``klt`` tracker backend (:mod:`services.tracker.klt`): the video tracker's defaults and
``SPARSE``, the gateway's, for image sets that come with gaps."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class KltConfig:
    win: int = 15
    levels: int = 2  # pyramid levels: motions up to about 30 px a frame (a third took still points a tile over)
    fb_max: float = 0.8  # px, forward-backward disagreement
    patch: int = 7  # px, side of the NCC patch (11 tracks the gantry's streaked beam better, the arm worse)
    ncc_min: float = 0.6  # against the patch in the previous frame
    anchor_ncc: float = 0.7  # against the warped reference patch, to re-anchor a track on the reference frame
    anchor_shift: float = 2.0  # px, the most an anchor refinement may move a track
    anchor_iterations: int = 4
    reference_ncc_min: float = 0.45  # below this against the warped reference patch a track is cut, ...
    recent_ncc: float = 0.85  # ... unless its patch matches this closely the one it had when that check last passed
    reid_shift: float = 10.0  # px, the farthest a re-identified track may land from its prediction (not a tile on)
    neighbours: int = 8
    search_neighbours: int = 32  # the wider neighbourhood whose affine motion places and warps a lost track, ...
    search_patch: int = 11  # px, ... the side of its reference patch aligned there (a 7 px one matched elsewhere), ...
    search_ncc: float = 0.75  # ... the NCC that patch must reach, ...
    search_shift: float = 3.0  # px, ... and the most the alignment may move it
    search_warped_ncc: float = 0.85  # ... or, failing that, once its warp is refined too, this NCC, ...
    search_warped_area: float = 1.5  # ... with an area within this factor of the neighbourhood's warp
    backward: bool = True
    # A lost track is searched for in each of the first ``search_all`` frames it is missed in, then in every
    # ``search_every``-th (staggered over the tracks). In a video the gap filling recovers the frames between,
    # and the depth-aided completion what no search finds.
    search_all: int = 2
    search_every: int = 6


# For images that come with gaps (the gateway's, as clients send them): a point may move far between two, so one
# pyramid level more and a wider search, and a larger patch to tell it from others when it is searched for from
# the reference frame alone. Each image there is all a client sends, with no gap filling or completion behind it,
# so lost points are searched for more often.
SPARSE = KltConfig(levels=3, patch=11, reid_shift=25.0, search_all=8, search_every=3)
