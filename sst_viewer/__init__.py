"""sst explorer: panels, heatmap, playback, off-screen figures and video."""
