"""The main job of the README (``make demo``): an orchestrator above the three packages.

It runs identification (``telemicro-id``), design and gate (``telemicro-design``) and the runtime
(``telemicro-runtime``) through their console commands and compares the C loop with the Python
simulation; no package below imports it.  ``python -m telemicro_demo --out DIR``.
"""
