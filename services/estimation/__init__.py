"""Estimation: joint values of a learned model from new images: a stream of image sets (:mod:`.image_sets`, the
gateway's) and recorded sequences (:mod:`.sequence`, ``obik estimate`` and the demo)."""
