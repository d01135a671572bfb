"""``python -m continuum_wrench`` runs the command-line interface."""

from continuum_wrench.cli import main

raise SystemExit(main())
