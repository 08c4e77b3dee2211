"""Measuring the methods: joint errors against ground truth (:mod:`.evaluate`), smoothness and
bone-length statistics (:mod:`.metrics`), the registry of every method by name (:mod:`.methods`),
the peer methods (:mod:`.baselines`: filters and learned baselines) and the report's data
(:mod:`.collect`). Above ``method/``; the report writer and the figures sit above it.
"""
