"""armfleet: adapt one trained robot policy to a new robot arm from about five demonstrated motions.

An implementation of Ghadirzadeh, Chen et al., "Bayesian Meta-Learning for Few-Shot Policy Adaptation Across
Robotic Platforms" (IROS 2021).
"""

from armfleet.errors import ArmfleetError

__version__ = "0.1.0"
__all__ = ["ArmfleetError", "__version__"]
