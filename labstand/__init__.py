"""labstand: modal testing and vibration-control design for a tensioned membrane strip.

Import packages: :mod:`labstand` (roles, physics, signals, orchestration), :mod:`drivers` (real
instruments) and :mod:`sim_backends` (simulated instruments driven by the FE model).
"""

__version__ = "0.1.0"
