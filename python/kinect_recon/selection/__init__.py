"""Choosing the trained predictor by cross-validation: the GP hyper-parameters and energy weights
(:mod:`.tune`, ``train --tune``) and the predictor configuration per joint (:mod:`.select`,
``train --select``). Above ``evaluation/``: candidates are scored as the evaluation scores them,
the peer methods included.
"""
