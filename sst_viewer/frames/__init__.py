"""Frames as they are needed: lazy per-frame arrays, their sources, cache and worker.

The worker fills them in the background while the window is open.
"""
