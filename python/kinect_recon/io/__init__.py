"""Files in and out: recordings as CSV/NPZ (:mod:`.csv_npz`, the interchange format of FORMATS.md),
BVH motion capture (:mod:`.bvh`) and its mapping onto Kinect joints (:mod:`.mocap`), and one
importer per data set of real recordings: :mod:`.keraal`, :mod:`.msr` (MSR Action3D),
:mod:`.uiprmd` (UI-PRMD), with :mod:`.sync` (their mocap-to-sensor lag).

This package's face is what ``kinect_recon.io`` held before it was a package (issue 26).
"""

from __future__ import annotations

from .csv_npz import (NPZ_ERRORS, PAIR_TAGS, SUFFIXES, Pair, comment_lines, comment_tags, csv_header,
                      find_pairs, format_csv_row, load_pairs, npz_member, npz_problem, read_number_rows,
                      read_pair, read_sequence, write_pair, write_sequence, write_sequence_to)

__all__ = ["NPZ_ERRORS", "PAIR_TAGS", "SUFFIXES", "Pair", "comment_lines", "comment_tags", "csv_header",
           "find_pairs", "format_csv_row", "load_pairs", "npz_member", "npz_problem", "read_number_rows",
           "read_pair", "read_sequence", "write_pair", "write_sequence", "write_sequence_to"]
