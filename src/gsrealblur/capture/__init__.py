"""Inputs: video and image-folder decoding, frame selection, and the synthetic demo capture."""
