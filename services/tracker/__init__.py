"""Tracking: keypoint tracks per camera, lifted to 3D and fused across cameras."""
