"""telemicro_runtime: the controller's generated C code and its 10 kHz loop against a simulated,
UDP or Comedi rig (``telemicro-runtime generate | build | run``)."""
from telemicro_contract import __version__

__all__ = ["__version__"]
