"""What the command line (:mod:`kinect_recon.cli`) runs: the live loop (:mod:`.live`), batch
reconstruction (:mod:`.batch`, one file's job in :mod:`.batch_jobs`, the Dask backend in
:mod:`._dask`), the demo (:mod:`.demo`) and the evaluation report writer (:mod:`.report`).
"""
