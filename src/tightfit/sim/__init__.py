"""The simulated workcell: arm, hand, pegs, holes, camera, and ground truth for evaluation.

Only the evaluator, the tests and the oracle tracker may read ground truth; the controller
gets the robot interfaces (tightfit.robot) and nothing else.
"""
