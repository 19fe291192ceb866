"""The recorder: each test's HDF5 log written from the loop's rings, in a process of its own.

rig.recorder.core holds the recorder's loop, rig.recorder.main its process, rig.recorder.client the
front end's handle (rig.session.recording uses it). The supervisor knows nothing of it: the run
engine starts one recorder per supervisor, beside the loop, over the same channel set.
"""
