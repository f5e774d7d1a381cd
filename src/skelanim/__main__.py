"""``python -m skelanim``: the ``skelanim`` command line."""
from .cli import main

raise SystemExit(main())
