# The task library (DESIGN section 9): primitives under `tasks:` and compositions under
# `sequences:`.  Loaded by dynmanip_core.config.load_tasks, which checks every name against
# config/arm.yaml (surfaces) and config/objects.yaml (objects, edges, vertices).
# README.md "Config files" documents every key.
tasks:
  # A dynamic-grasp carry: the block lies flush on `top` (its edge 0, the 7.6 cm bottom face,
  # starting 0.80 m along the surface) while the arm turns from rest at 0 rad to rest at
  # 0.3 rad.  Holding it at rest there needs mu >= tan(0.3) = 0.31.
  carry:
    description: carry the block on the top face from 0 rad to 0.3 rad, at rest at both ends
    object: block
    phases: g
    knots: 7
    samples: 20
    objective: min_mu
    mu_max: 3.0
    initial:
      theta: 0.0
      dtheta: 0.0
      contact: {surface: top, s: 0.80, edge: 0}
    limits:
      theta_end: [0.3, 0.3]
      durations:
        g1: [0.5, 2.0]
    end_at_rest: true

  # ---- The paper's four tasks (Lynch and Mason 1996, section 6) -------------------------
  # assumption (planner option, bench/RESULTS.md "SLSQP backends"): the snatch, the roll and
  # the demo's throw and rolling throw run SLSQP's iteration compiled (slsqp: numba).  They
  # plan at the same mu as with scipy's routine (to 1e-6; 10 of 10 runs with the starts'
  # last bits perturbed), up to 1.3x faster (the snatch).  The throw gains nothing from it,
  # and the rolling throw and demo_roll, whose QPs are ill-conditioned, were tuned on
  # scipy's path and keep it (docs/design-notes.md, "Two SLSQPs").
  # Snatch (rg): "transfer an object initially at rest on a table to rest on the
  # manipulator. The manipulator accelerates into the object"; 9 knots; "the goal is any
  # statically stable configuration after the roll"; slowed down "the block is simply pushed
  # off the table", sped up "the block is thrown".
  # assumption (geometry; the paper shows it only in its Figure 5): the block stands on its
  # short face (edge 3 down, phi = pi/2) on a table (top at y = -0.6093 m, from the block's
  # corner to x = 0.45 m).  The arm hangs straight down (theta0 = -pi/2) with the tip of the
  # palm (s = 0.098 m) touching the block's bottom-left corner (vertex 3); the palm is then at
  # 45 deg to the block's bottom face (psi0 = 3 pi/4).  Swinging counter-clockwise the palm
  # pushes the corner to the right; fast enough the block tips on that corner until its long
  # face (edge 2) lands on the palm, and the arm brings it to rest.
  # assumption (planner option, docs/design-notes.md "Random starts per task"): 1 seeded
  # random start after the shaped guesses, not 4: its plan comes from its third shaped
  # guess, its random starts end at mu 0.99 to 1.56, and with 1 all 10 robustness runs
  # planned at the mu they had with 4, to the last bit.  It starts from one shaped guess,
  # sweep_long (the longest sweep), not all three: the other two end feasible at mu 1.47
  # and 1.44 in all 10 runs and never won, and the plan is the same to the last bit.
  # assumption (planner option feasible_stall_iterations, docs/design-notes.md "Robust
  # SQP"): an SLSQP run with a feasible iterate in hand ends after 15 iterations without
  # progress, not 30.  Its winning run finds its best point by iteration 12 and spent 30
  # more confirming it; with 15 all 10 robustness runs plan the same to the last bit, in 40 %
  # fewer evaluations (169 against 281); with 10 the plan changes (mu 1.446).
  snatch:
    description: snatch the block off a table onto the palm (rg)
    object: block
    phases: rg
    knots: 9
    samples: 30
    objective: min_mu
    mu_max: 3.0
    planner: {slsqp: numba, random_starts: 1, guesses: [sweep_long],
              feasible_stall_iterations: 15}
    initial:
      theta: -1.5707963267948966
      dtheta: 0.0
      contact: {surface: palm, vertex: 3, s: 0.098, psi: 2.356194490192345}
    roll: {to_edge: 2}
    limits:
      theta: [-1.75, 1.5]
      durations:
        roll: [0.02, 0.6]
        g2: [0.1, 1.5]
    end_at_rest: true
    obstacles:
      - {name: table, start: [0.1243, -0.60929646], end: [0.45, -0.60929646], thickness: 0.03}

  # Throw (gf): "the arm reorients [the block] on the palm by throwing and catching it"; 7
  # knots; "the goal is a catching configuration where the block is overrotated to
  # counteract its angular velocity".
  # assumption: the block starts on its long face (edge 0) 1 cm up the palm, the arm at rest
  # at -0.7 rad (palm 0.085 rad from level); it is caught at the same arm angle, turned about
  # a quarter turn onto its short face (edge 3): it lands first on that face's back corner
  # (vertex 3, s = 0.025 m), over-rotated by 0.4 rad (psi = pi/2 + 0.4), so that the moment
  # of its falling momentum about that corner counters its counter-clockwise spin and it
  # settles back onto edge 3 (the planner requires the turn after impact to go that way).
  # assumption (planner option, docs/design-notes.md "Robust SQP"): the catch's second stage
  # starts SLSQP at once from where its first stage ended (touchdown_restore false), with no
  # restoration first: all 8 starts then reach mu 0.4631 (6 of 8 with it), with 28 % fewer
  # evaluations, and the 10 robustness runs keep their mu (bench/RESULTS.md "The throw's
  # second stage without a restoration").
  throw:
    description: throw the block off the palm and catch it a quarter turn over (gf)
    object: block
    phases: gf
    knots: 7
    samples: 30
    objective: min_mu
    mu_max: 3.0
    planner: {touchdown_restore: false}
    initial:
      theta: -0.7
      dtheta: 0.0
      contact: {surface: palm, s: 0.01, edge: 0}
    goal:
      catch: {theta: -0.7, surface: palm, vertex: 3, s: 0.025, psi: 1.9707963267948966}
    limits:
      durations:
        g1: [0.1, 1.5]
        flight: [0.1, 1.0]

  # Roll (grg): the 27 cm square frame rolls from one stable edge to the next on the arm;
  # 9 knots; "the contact friction mu is set to 1.5 and the objective is to minimize the
  # (squared) impact velocity at the end of the roll"; "we also limit the end angle of the
  # arm" (otherwise the optimum ends at -45 degrees with zero impact velocity).
  # assumption: the frame starts flat on the top face (edge 0 from s = 0.55 m) with the arm
  # at rest at 0 rad, rolls clockwise on its front vertex (vertex 1) onto edge 1, and the arm
  # must end within +-0.4 rad of level.
  # assumption (planner option, bench/RESULTS.md "Stall windows per task"): an SLSQP run
  # with a feasible iterate ends once its best objective has not improved in 10 iterations
  # (30 by default).  The same plan, bit for bit, a third sooner; with the starts' last bits
  # perturbed 10 of 10 runs plan, as with 30.
  roll:
    description: roll the square frame onto its next edge, minimum impact velocity (grg)
    object: frame
    phases: grg
    knots: 9
    samples: 30
    objective: impact_velocity
    mu: 1.5
    initial:
      theta: 0.0
      dtheta: 0.0
      contact: {surface: top, s: 0.55, edge: 0}
    roll: {to_edge: 1}
    planner: {stall_iterations: 10, slsqp: numba}
    limits:
      theta_end: [-0.4, 0.4]
      durations:
        g1: [0.1, 1.5]
        roll: [0.05, 1.0]
        g2: [0.1, 1.5]
    end_at_rest: true

  # Rolling throw (grf): the 7.6 cm cube "rotates half a revolution clockwise before landing
  # on the arm in the same position"; 9 knots; the paper's plan needs mu = 1.011 and notes
  # mu > 1 is needed to apply a clockwise torque through the rolling vertex.
  # assumption: the cube starts flat on the top face (edge 0 from s = 0.80 m), arm at rest at
  # 0 rad; it rolls clockwise on its front vertex (vertex 1), is released, and lands with the
  # arm back at 0 rad, turned -pi: its old top face (edge 2) lands flat where edge 0 was
  # (vertex 2 at s = 0.80 m, psi = -pi).  A flat landing is a plastic line impact that stops
  # the spinning cube at once if its impulse fits the edge's friction cone; landing on a
  # corner instead would leave it pivoting at ~10 rad/s, which no friction below 3 holds.
  # What binds the plan's mu (1.23) are the roll's friction cones early in the roll, with the
  # cube still nearly flush; the flat landing itself needs only |v_x / v_y| ~ 0.06 (README).
  # assumption (planner row, README "Known gaps"): the roll begins exactly as vertex 0's
  # normal force reaches zero (roll_exact_onset; mu 1.015 instead of 1.0025).  Without it
  # the roll began 2.6 ms late in replay, and the cube, ahead of its plan by 17 mrad at the
  # release, needed friction 1.05 x mu in the last 0.7 ms before it (roll-slip at 1.05 x).
  # assumption (planner option, bench/RESULTS.md "Planner robustness"): a restoration may
  # evaluate 140 times, not 60.  With 60 it often stopped short of the feasible set, and with
  # the starts' last bits perturbed (1e-9) 8 of 10 runs found a plan, 4 of them within 2 % of
  # mu 1.0 (1.0010 to 1.043); with 200, 10 of 10, 8 within 2 % (1.013 to 1.031).  140, not
  # 200 (bench/RESULTS.md "The rolling throw's restorations capped at 140"): the first
  # restoration creeps to its cap on every path, and in 110 perturbed runs on three sets of
  # seeds 105 plan within 2 % (104 with 200) in a fifth fewer evaluations.  A
  # restoration that has stalled (its cost down by less than 1 % in 20 steps) ends early:
  # the same plan, about 0.5 s sooner.  An SLSQP run with a feasible iterate ends once its
  # best objective has not improved in 20 iterations (30 by default): the same plan again,
  # 10 % sooner, and as robust (bench/RESULTS.md "Stall windows per task").
  # assumption (samples, bench/RESULTS.md "The rolling throw on 25 samples"): 25 samples per
  # phase, not 30.  With the starts' last bits perturbed 10 of 10 runs plan within 2 % of
  # mu 1.0 (8 of 10 at 30) and the winning start takes about 150 ms (250 at 30).  Which
  # basin the starts find depends on the grid as much as on the starts: 22, 24, 26, 27 and
  # 28 samples gave 0, 0, 9, 3 and 0 of 10 within 2 %, 20 gave 7.
  # assumption (planner option, docs/design-notes.md "Random starts per task"): 1 seeded
  # random start after the shaped guesses, not 4: its random starts 2 to 4 never won, and
  # with 1 all 10 robustness runs planned at the mu they had with 4, to the last bit.  It
  # starts from one shaped guess, windback (the arm wound back, then whipped up), not all
  # four: in the 10 robustness runs windback won every run that planned, the other three
  # were feasible 3 times in 30 (at mu 1.08 to 1.09) and took 58 % of the time, and the
  # plan is the same to the last bit.  Up to 3 retry batches (each a random start and a jittered copy of
  # windback), not 1: windback fails in about 1 run in 5 with its last bits perturbed,
  # and a copy of it 1e-3 off plans in about 2 of 3 (10 of 10 robustness runs with 3
  # batches, 9 with 1, 8 with random starts alone).
  # assumption (planner options, bench/RESULTS.md "Stall rules for the rolling throw's other
  # paths"): an SLSQP run with a feasible iterate ends once its best mu has not improved in 5
  # iterations (feasible_stall_iterations), and the stall rules count a fall of less than 30 %
  # (stall_violation 0.3, not 1 %) as no progress.  The plan as configured (at the cap of 200
  # then) was the same to the last bit (its winning start converged in 8 iterations) in 31 %
  # fewer evaluations (366, not 531; 329 since the cap of 140): its random start, infeasible,
  # stops sooner.  In 30 runs with the starts' last bits
  # perturbed, 30 plan within 2 % of mu 1.0 as before, 19 at the same mu to the last bit, 9
  # within 0.0042 above and 2 below it; their winning starts take 27 % fewer evaluations
  # (median 322, not 444), the runs 32 % fewer in all.
  rolling_throw:
    description: roll the cube, release it, half a turn clockwise, land in place (grf)
    object: cube
    phases: grf
    knots: 9
    samples: 25
    objective: min_mu
    mu_max: 3.0
    initial:
      theta: 0.0
      dtheta: 0.0
      contact: {surface: top, s: 0.80, edge: 0}
    roll: {to_edge: 1}
    planner: {roll_exact_onset: true, restore_max_nfev: 140, restore_stall_iterations: 20,
              stall_iterations: 20, feasible_stall_iterations: 5, stall_violation: 0.3,
              random_starts: 1, guesses: [windback], retry_batches: 3}
    goal:
      catch: {theta: 0.0, surface: top, vertex: 2, s: 0.80, psi: -3.141592653589793}
    limits:
      durations:
        g1: [0.1, 1.5]
        roll: [0.02, 0.6]
        flight: [0.1, 1.0]

  # ---- The demo sequence's primitives: one block from the table to a rolling throw -------
  # Each starts where the one before it ends (plan_sequence checks it).  After the snatch
  # (and the carry to -0.7 rad) the block lies on its long face (edge 2) on the palm from
  # s = 0.022 m.
  # assumption (which faces): a roll of the block in grasp starts with the contact force
  # through the pivot corner; the force must then lean from the normal by about
  # atan(half the face / the CM height): mu >= 0.038 / 0.025 = 1.52 to tip it off a long
  # face, mu >= 0.025 / 0.038 = 0.66 to tip it off a short face (the paper's bound of 1.0 for
  # the cube).  The roll must end on the face the rolling throw starts from, so one of the
  # two needs mu >= 1.5.  The demo puts it in the roll (long face onto short face, planned
  # mu 1.63) and lets the rolling throw start standing on a short face (mu 0.66, its bound);
  # in the first design's order (short onto long, mu 0.76, then a rolling throw off the long
  # face, edge 2 from s = 1.0 m) the rolling throw found no plan in 8 starts.
  # demo_throw: tossed off the palm onto the top face, a third of a turn counter-clockwise,
  # landing flat on edge 0 (its old top face) from s = 0.85 m with the arm at rest at
  # -0.2 rad.  assumption (catch pose): chosen inside the set of poses a release from the
  # palm reaches (a sweep of release angle, speed and catch angle, README "The demo"): the
  # block is in grasp until release, so (theta_r, dtheta_r) fix its flight, and a landing on
  # its short face as first designed (vertex 1 at s = 0.95 m, over-rotated 0.4 rad, arm at
  # -0.3 rad) is reached only by a release that leaves the block pivoting on that corner at
  # 12 to 14 rad/s: the pivot's normal force turns negative before the face lands (the block
  # would fly off its corner), which no mu holds.  A flat landing is a line impact that stops
  # the block at once; this one needs mu ~0.1 (release at 0.02 rad and 4.1 rad/s, 0.52 s of
  # flight; the block falls at 2.7 m/s, nearly along the surface normal).
  # assumption (planner option, docs/design-notes.md "Shaped guesses per task"): one shaped
  # guess, swing, before the 4 random starts, not all four.  In the 10 robustness runs
  # (noise keyed by start) the lowest mu, 0.0974, came from swing or random starts 1 and 4;
  # pump and arc ended at 0.27 and windback at 0.0983, which random starts reach too.  9 of
  # the 10 runs plan the same to the last bit (the tenth at the same mu 0.0983, from
  # another start), in 22 % less time.
  demo_throw:
    description: "demo: throw the block from the palm onto the top face (gf)"
    object: block
    phases: gf
    knots: 7
    samples: 20
    objective: min_mu
    mu_max: 3.0
    planner: {slsqp: numba, guesses: [swing]}
    initial:
      theta: -0.7
      dtheta: 0.0
      contact: {surface: palm, s: 0.022, edge: 2}
    goal:
      catch: {theta: -0.2, surface: top, vertex: 0, s: 0.85, psi: 0.0}
    limits:
      durations:
        g1: [0.1, 1.5]
        flight: [0.1, 1.0]

  # demo_roll: lying on edge 0 from s = 0.85 m (where the throw put it; the carry brings the
  # arm to 0 rad), the block tips clockwise over its front corner (vertex 1, s = 0.926 m)
  # onto its short face (edge 1, from s = 0.926 m).  assumption: samples 30 (not 20): at 20
  # the solver's roll integration ends 2.3 mrad off the re-check's 4x finer one, over its
  # 2 mrad tolerance.  The roll-landing rows keep vertex 2's plastic impact from leaving the
  # block enough energy to tip on over vertex 2 (tip_on_margin 0.2).
  # assumption (planner rows against the roll's instability, README "The demo"): the block
  # pivoting on vertex 1 is an inverted pendulum, whose errors grow about e^(14 t).  Without
  # them the minimum-mu roll (mu 1.589, 0.78 s) crossed its tipping point (CM over vertex 1)
  # at 0.7 rad/s and began with vertex 0 still carrying 0.003 m g, so a replay began it 4 ms
  # late, landed 92 ms early at 12.1 rad/s and tipped on onto edge 2.  Here the roll begins
  # exactly as vertex 0's normal force reaches zero (roll_exact_onset) and turns at least
  # 1.5 rad/s relative to the arm once 0.25 s into it (roll_min_rate, roll_rate_ramp: the
  # least rate rises quadratically from rest).  A roll begun 4 ms late then lands within
  # 6 ms of the plan, at 8.3 rad/s instead of 8.6 (model roll); the price is mu 1.68 (1.632
  # on the basin the 2-round solve found).  (Rates 1.0, 1.2 and 2.0 rad/s, ramps 0.3 and
  # 0.35 s, and either row alone found no plan in 8 starts.)
  # assumption (planner option, bench/RESULTS.md "Planner robustness"): 4 rounds of
  # restoration and SLSQP per start, not 2 (with 2, and the margin below as by default, 2 of
  # 10 runs with the starts' last bits perturbed found a plan; with 4, 10 of 10).  Now 5:
  # with the noise keyed by start (below) 4 rounds left one robustness run of 10 with no
  # plan after 3 retry batches (1.5 s); a fifth round plans it from windup (mu 1.552, 0.67
  # s), and the other 9 runs plan as with 4, to the last bit.
  # assumption (planner options, docs/design-notes.md "The tip margin at a handover"): the
  # lifting end's tip margin falls to 0 over the last 3 sample intervals of g1
  # (handover_ramp 3), not at its last sample alone, and the roll takes 8 RK4 steps per
  # sample interval, not 4.  With the margin's whole 0.03 m g at the sample before the onset,
  # the exact onset (0 there, one interval later) was out of reach: every start's NLP stalled
  # 1.7e-3 infeasible through all 4 rounds (2.4 to 3.0 s a plan, mu 1.681).  With the ramp
  # the NLP is met to 1e-7; the finer roll keeps the rolls it then finds within the
  # re-check's 2 mrad (at 4 steps they ended 2.7 to 6.5 mrad off).  mu 1.629, 1.2 s a plan,
  # 10 of 10 perturbed runs (mu 1.547 to 1.629); ramp 3 at 4 steps 5 of 10, ramp 4 at 8
  # steps 7 of 10, ramp 3 at 8 steps with 2 rounds 7 of 10.  13 and 15 knots found plans
  # (before the ramp) at mu 1.58 to 1.98.
  # assumption (planner options, docs/design-notes.md "Random starts per task" and "Shaped
  # guesses per task"): one start, the shaped guess windup, with no random start.  Of the
  # four guesses windup won 6 of the 10 robustness runs (noise keyed by start) and the
  # retry batch's random start 2; the other three guesses and the first batch's random
  # start were never feasible, so the plan is the same to the last bit.  Up to 3 retry
  # batches, not 1, each a copy of windup 1e-3 off: 9 of 10 robustness runs plan (mu 1.544
  # to 1.629), where a retry batch of a random start alone planned 8 (one at mu 3.0) and
  # 3 batches of a random start and a copy 9 (one at 1.846); 0.54 s a run against 0.76 s
  # (median).  Now 5 batches: over 20 robustness runs (5 rounds a start, below) 3 left run
  # 18 with no plan (3.1 s); the fourth and fifth find one at mu 2.0 (2.8 s).  A batch runs
  # only when the ones before found nothing, so the other 19 plan as with 3, to the last bit.
  # assumption (planner option feasible_stall_iterations): an SLSQP run with a feasible
  # iterate in hand ends after 15 iterations without progress, not 30 (a run without one
  # keeps the 30 its rounds need).  Its last run starts feasible at its best point and
  # spent 30 iterations confirming it.  The plan is the same to the last bit, in 13 % fewer
  # evaluations (312 against 358); 8 of 10 robustness runs plan the same to the last bit
  # and the other two 4e-6 and 5e-4 higher (1.5969 against 1.5964); with 10, 6 of 10.
  demo_roll:
    description: "demo: tip the block from its long face onto its short face (grg)"
    object: block
    phases: grg
    knots: 9
    samples: 30
    objective: min_mu
    mu_max: 3.0
    initial:
      theta: 0.0
      dtheta: 0.0
      contact: {surface: top, s: 0.85, edge: 0}
    roll: {to_edge: 1}
    planner: {roll_exact_onset: true, roll_min_rate: 1.5, roll_rate_ramp: 0.25,
              restore_rounds: 5, handover_ramp: 3, roll_substeps: 8, random_starts: 0,
              guesses: [windup], retry_batches: 5, feasible_stall_iterations: 15}
    limits:
      theta_end: [-0.3, 0.3]
      durations:
        g1: [0.1, 1.5]
        roll: [0.05, 1.0]
        g2: [0.1, 1.5]
    end_at_rest: true

  # demo_rolling_throw: standing on its short face (edge 1 from s = 0.926 m) the block rolls
  # on its front corner (vertex 2), is released, turns half a revolution clockwise and lands
  # flat on its other short face (edge 3) with vertex 3 where vertex 1 was (psi = -3 pi / 2).
  # assumption (planner options, as the rolling throw's were before its cap of 140,
  # bench/RESULTS.md "Planner robustness"): a restoration may evaluate 200 times, not 60,
  # and ends once it stalls:
  # 10 of 10 runs with the starts' last bits perturbed found a plan, 7 of 10 with 60 (and
  # with 4 or 3 rounds per start).  11 knots
  # found a plan from 75 of 80 starts, at mu 0.703, whose vertex 3 grazed the arm 0.2 mm
  # deep after the release, which threw the block off in replay; the re-check now rejects
  # it (README "Known gaps"), and 11 knots plan at mu 0.732.
  # assumption (planner options, docs/design-notes.md "Random starts per task" and "Shaped
  # guesses per task"): one start, the shaped guess windback (as the rolling throw), with
  # no random start.  windback won all 10 robustness runs; the other three guesses and
  # the random starts were never feasible in 20 perturbed runs (the random start took 40 %
  # of the time), so the plan is the same to the last bit.  A retry batch holds a copy of
  # windback 1e-3 off.
  # assumption (planner option handover_ramp, docs/design-notes.md "The tip margin at a
  # handover"): the grasp's tip margin falls to 0 over the last 2 sample intervals before
  # the roll, not 1, as in demo_roll.  All 10 robustness runs plan at mu 0.6617 (0.6641
  # with 1, above the 0.658 that tipping off a short face needs), in 15 % less time; with
  # 3, 8 of 10 runs plan.
  demo_rolling_throw:
    description: "demo: rolling throw of the block, half a turn, landing in place (grf)"
    object: block
    phases: grf
    knots: 9
    samples: 20
    objective: min_mu
    mu_max: 3.0
    initial:
      theta: 0.0
      dtheta: 0.0
      contact: {surface: top, s: 0.926, edge: 1}
    roll: {to_edge: 2}
    goal:
      catch: {theta: 0.0, surface: top, vertex: 3, s: 0.926, psi: -4.71238898038469}
    planner: {restore_max_nfev: 200, restore_stall_iterations: 20, slsqp: numba,
              random_starts: 0, guesses: [windback], handover_ramp: 2}
    limits:
      durations:
        g1: [0.1, 1.5]
        roll: [0.02, 0.6]
        flight: [0.1, 1.0]

sequences:
  # The composed demo (paper section 5.1: primitives "glued together" by static-equilibrium
  # carries): one block from the table through a throw, a roll and a rolling throw.
  demo:
    description: snatch, carry, throw and catch, roll, rolling throw, all with the block
    object: block
    steps:
      - snatch
      - {carry: {theta: -0.7, duration: 1.0}}
      - demo_throw
      - {carry: {theta: 0.0, duration: 0.8}}
      - demo_roll
      - {carry: {theta: 0.0, duration: 0.8}}
      - demo_rolling_throw

