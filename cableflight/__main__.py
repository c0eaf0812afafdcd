"""`python -m cableflight` is the `cableflight` command."""

from cableflight.cli import main

raise SystemExit(main())
