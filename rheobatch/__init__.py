"""rheobatch: FE simulation and parameter identification of rheological bodies."""
__version__ = "0.1.0"

from .scene import from_dict, load, preset  # noqa: E402,F401
from .simulate import simulate  # noqa: E402,F401
