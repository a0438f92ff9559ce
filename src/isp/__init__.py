"""Image-to-Sphere Policy (ISP): SO(3)-equivariant diffusion policies from one eye-in-hand camera."""

from isp.policies.base import Policy, load_policy, make_policy, policy_names

__version__ = "0.1.0"
__all__ = ["Policy", "load_policy", "make_policy", "policy_names", "__version__"]
