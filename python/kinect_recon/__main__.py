"""``python -m kinect_recon`` runs the command line."""

from .cli import main

raise SystemExit(main())
