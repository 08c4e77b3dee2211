"""The live loop in user code: one Reconstructor per tracked user, public API only.

    python examples/live_loop.py [SOURCE]     # SOURCE as for `kinect-recon live --source`
"""
import sys

import kinect_recon as kr
from kinect_recon.capture import open_source

model = kr.load_default_model()                                # or kr.load_model("model.npz")
spec = sys.argv[1] if len(sys.argv) > 1 else "replay:" + str(kr.default_model_path().with_name("simulated_sample.kinect.npz"))
HEAD = model.skeleton.index("Head")
users: dict[int, kr.Reconstructor] = {}
with open_source(spec, model.skeleton) as source:              # openni, replay:FILE, sim:BVH
    for frame in source:
        for uid in frame.lost:                                 # a user left: forget its state
            users.pop(uid, None)
        for user in frame.users:
            if user.user_id not in users:                      # a new id gets a fresh Reconstructor
                users[user.user_id] = kr.Reconstructor(model)
            fixed = users[user.user_id].step(user.positions, user.states, frame.time)  # (J, 3) m
            if frame.index % 30 == 0:
                print(f"t={frame.time:6.2f}s user {user.user_id} head {fixed[HEAD].round(3)}")
