"""sst core: body model, motions, corpus, mesh I/O, network, training, transfer, metrics.

Headless by design: nothing here imports the viewer, pyvista or VTK.
"""
