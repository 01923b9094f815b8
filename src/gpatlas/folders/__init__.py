"""The folders gpatlas writes and reads: a run folder (:mod:`gpatlas.folders.run`) and a
campaign folder (:mod:`gpatlas.folders.campaign`). Their file names and formats are defined
here only; nothing here imports the explorer or the simulator, so that the reports can read
the folders without them."""
