# What the real world is like, as opposed to what the planner assumes: read by the hybrid
# simulator (DESIGN section 6), never by the planner.  Loaded by dynmanip_core.config.load_world.
world:
  # True friction coefficient between the objects and the arm's foam.
  # assumption: 1.6, above every mu the paper's plans need (snatch 0.609, throw 0.156,
  # rolling throw 1.011, roll planned with mu fixed at 1.5), so the paper's plans can succeed
  # in simulation; a test that wants slip lowers it.
  mu_true: 1.6
