# What the real world is like, as opposed to what the planner assumes: read by the hybrid
# simulator (DESIGN section 6), never by the planner.  Loaded by dynmanip_core.config.load_world.
world:
  # True friction coefficient between the objects and the arm's foam.
  # assumption: 1.8, above every mu the shipped plans need (the paper's: snatch 0.609,
  # throw 0.156, rolling throw 1.011, roll planned with mu fixed at 1.5; ours: the demo
  # sequence 1.629, set by its roll off the block's long face, which geometry puts at 1.52 or
  # more), with the 5 % margin the replay tests give (1.05 x 1.629 = 1.711), so every plan
  # can succeed in simulation; a test that wants slip lowers it.  (1.6 until the demo's roll
  # needed 1.632: run at 1.6 its first grasp slipped; 1.75 while it needed 1.681.)
  mu_true: 1.8
