"""``python -m telemicro_demo``: see :mod:`telemicro_demo.demo`."""
from .demo import main

raise SystemExit(main())
