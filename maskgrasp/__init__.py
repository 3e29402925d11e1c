"""maskgrasp: language-driven grasp detection with mask-guided attention.

This package import stays free of torch: `maskgrasp.geometry`, `maskgrasp.metrics`,
`maskgrasp.imageio` and `maskgrasp.pipeline` are used by the torch-free service. Training code imports torch itself.
"""

__version__ = "0.1.0"
