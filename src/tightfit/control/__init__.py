"""The insertion controller: IK, motion planning, servo loops, spiral insertion, Algorithm 1.

It sees the world only through tightfit.robot interfaces and a tracker (a test enforces that
nothing here imports tightfit.sim).
"""
