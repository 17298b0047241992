"""Moved: the simulator is the package ``hibridge.simulation`` (it sits above ``features``).

This module only re-exports its public names so that ``from hibridge.data.simulate import
simulate`` keeps working; new code imports from ``hibridge.simulation``.
"""

from hibridge.simulation import *  # noqa: F403
from hibridge.simulation import __all__  # noqa: F401
