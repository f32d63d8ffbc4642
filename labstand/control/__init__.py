"""LQR control of the strip by its bimorph, and what grows from it (LQG, sensor placement, the stand's
discrete controller with its signal chain, its runtime, ring-down damping).

>>> from labstand.control import design_lqr, LqrWeights  # doctest: +SKIP
"""

from labstand.control.chain import DiscretePlant, SignalChain, discretise
from labstand.control.discrete import (DiscreteLqg, FullPlant, LoopCheck, LqgSpec, StandDesign, check_loop,
                                       design_discrete_lqg, design_for_stand)
from labstand.control.lqg import KalmanDesign, SensorRanking, design_kalman, rank_sensors, scan_points_m, simulate_lqg
from labstand.control.lqr import (FullOrderCheck, LqrDesign, LqrWeights, check_full_order, design_lqr,
                                  energy_weight_full, energy_weight_modal, riccati_residual)
from labstand.control.ringdown import DecayPole, envelope_damping, fit_decay, mode_pole
from labstand.control.runtime import LqgRuntime
from labstand.control.simulate import Simulation, paper_disturbance, settling_time, simulate_disturbance

__all__ = ["DecayPole", "DiscreteLqg", "DiscretePlant", "FullOrderCheck", "FullPlant", "KalmanDesign", "LoopCheck",
           "LqgRuntime", "LqgSpec", "LqrDesign", "LqrWeights", "SensorRanking", "SignalChain", "Simulation",
           "StandDesign", "check_full_order", "check_loop", "design_discrete_lqg", "design_for_stand",
           "design_kalman", "design_lqr", "discretise", "energy_weight_full", "energy_weight_modal",
           "envelope_damping", "fit_decay", "mode_pole", "paper_disturbance", "rank_sensors", "riccati_residual",
           "scan_points_m", "settling_time", "simulate_disturbance", "simulate_lqg"]
