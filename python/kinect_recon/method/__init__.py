"""The method: the trained model and its file (:mod:`.model`), training (:mod:`.train`), the
Rust-backed run-time (:mod:`.engine`: ``Reconstructor``, ``run_many``), the constant-bone skeleton
fit (:mod:`.skeleton_fit`) and its BVH export (:mod:`.bvh_export`), the causal normalisation the
learned peers and the novelty score share (:mod:`.normalise`), the novelty score (:mod:`.novelty`)
and the bundled models (:mod:`.default`). Above ``io/`` and ``reference/``, below ``evaluation/``.
"""
