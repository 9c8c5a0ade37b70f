"""Object-agnostic within-hand manipulation (paper III-B): contact geometry, the energy-based
equilibrium model of the underactuated hand, transition data, and the learned model g.

    from tightfit.handmodel import HandPolicy
    g = HandPolicy.load()                 # committed weights (tightfit/weights/handmodel/g.pt)
    a_dot = g([0.1, 0.0])                 # rad/s about the object frame's x, y -> actuator rad/s
    hand.actuate(a_dot, 0.05)

Nothing here imports the simulator except `simrig` and `evaluate` (evaluation only).
"""
from tightfit.handmodel.equilibrium import (Equilibrium, EquilibriumConfig, EquilibriumError, HandModel,
                                            UnreachableTriangleError, first_contact_centres, grasp_model)
from tightfit.handmodel.geometry import (ContactTriangleError, centre_triangle, contact_points, contact_triangle,
                                         object_frame, object_velocity)
from tightfit.handmodel.policy import HandPolicy, InvalidVelocityError, WeightsMismatchError

__all__ = ["ContactTriangleError", "Equilibrium", "EquilibriumConfig", "EquilibriumError", "HandModel", "HandPolicy",
           "InvalidVelocityError", "UnreachableTriangleError", "WeightsMismatchError", "centre_triangle",
           "contact_points", "contact_triangle", "first_contact_centres", "grasp_model", "object_frame",
           "object_velocity"]
