"""LQR control of the strip by its bimorph, and what grows from it (LQG, sensor placement).

>>> from labstand.control import design_lqr, LqrWeights  # doctest: +SKIP
"""

from labstand.control.lqg import KalmanDesign, SensorRanking, design_kalman, rank_sensors, scan_points_m, simulate_lqg
from labstand.control.lqr import (FullOrderCheck, LqrDesign, LqrWeights, check_full_order, design_lqr,
                                  energy_weight_full, energy_weight_modal, riccati_residual)
from labstand.control.simulate import Simulation, paper_disturbance, settling_time, simulate_disturbance

__all__ = ["FullOrderCheck", "KalmanDesign", "LqrDesign", "LqrWeights", "SensorRanking", "Simulation",
           "check_full_order", "design_kalman", "design_lqr", "energy_weight_full", "energy_weight_modal",
           "paper_disturbance", "rank_sensors", "riccati_residual", "scan_points_m", "settling_time",
           "simulate_disturbance", "simulate_lqg"]
