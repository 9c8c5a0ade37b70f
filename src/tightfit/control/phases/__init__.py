"""The phases of Algorithm 1, one module each, every one callable alone on an InsertionRun:
grasp (grasp, check, regrasp, lift), align (the wrist's yaw; Algorithm 2 to beta0 and beta_f),
approach (the planned move above the hole; Algorithm 3), spiral (until seated; the let-go) and
recovery (set down, find, start over)."""
