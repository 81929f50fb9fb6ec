# The one-joint direct-drive arm (DESIGN section 3), modelled on Lynch and Mason's NSK arm:
# "The hollow aluminum arm is centrally-mounted and 122 cm long with a 10 cm square
# cross-section. It also has a 'palm' mounted at a 45 degree angle. The top surface of the arm
# and the palm are used as manipulation surfaces. [...] they have been covered with a soft, 5 mm
# thick foam."  Those are the only figures the paper gives; every other number below is marked
# `assumption:`.
#
# Frames (DESIGN section 2): the link frame L has its origin on the joint axis and its x axis
# along the link; SI units, radians.  Loaded by dynmanip_core.config.load_arm.
arm:
  name: nsk_arm

  length: 1.22  # m, whole link, centrally mounted (x from -0.61 to +0.61 in L)  [paper]
  width: 0.10  # m, side of the square aluminium section (y from -0.05 to +0.05)  [paper]

  # Link inertia about the joint axis, kg m^2: tube + palm + foam + counterweight + hub.
  #
  # Tube: assumption: 3 mm aluminium wall, density 2700 kg/m^3.
  #   section area  A = 0.10^2 - 0.094^2 = 1.164e-3 m^2
  #   mass          m = 2700 * 1.164e-3 * 1.22 = 3.834 kg
  #   I = m L^2 / 12 + 2700 * L * (0.10^4 - 0.094^4) / 12
  #     = 3.834 * 1.22^2 / 12 + 2700 * 1.22 * 1.827e-6
  #     = 0.47557 + 0.00602 = 0.48159
  # Palm plate: assumption: aluminium, 0.10 m along the slope x 0.10 m deep x 6 mm thick,
  #   m = 2700 * 0.10 * 0.10 * 0.006 = 0.162 kg, centre behind its foam face at about
  #   (0.581, 0.084) m, r^2 = 0.3443 m^2:
  #   I = 0.162 * (0.3443 + 0.10^2 / 12) = 0.05591
  # Foam: assumption: 5 mm polyurethane foam, density 30 kg/m^3, 0.10 m deep.
  #   on top (x from -0.61 to 0.54, centre (-0.035, 0.0525)): m = 30 * 1.15 * 0.10 * 0.005
  #   = 0.01725 kg, I = 0.01725 * (1.15^2 / 12 + 0.035^2 + 0.0525^2) = 0.00197
  #   on the palm: m = 0.00148 kg at r^2 = 0.3405 m^2: I = 0.00051
  # Counterweight: assumption: a mass equal to palm plate + palm foam (0.1635 kg) bolted at
  #   the point mirror of their centre (under the -x end), so the link's centre of mass lies
  #   on the joint axis (the motor model, DESIGN section 7, has no link gravity term; the
  #   top foam's residual 0.006 N m is well below the Coulomb friction):
  #   I = 0.05591 + 0.00051 = 0.05642
  # Hub: assumption: 1.0 kg aluminium clamp, a 0.10 m x 0.10 m block about the axis:
  #   I = 1.0 * (0.10^2 + 0.10^2) / 12 = 0.00167
  # Sum: 0.48159 + 0.05591 + 0.00197 + 0.00051 + 0.05642 + 0.00167 = 0.59807
  link_inertia: 0.598

  # assumption: the cable wrap limits the joint to about +-172 degrees.
  theta_limits: [-3.0, 3.0]  # rad, (min, max)

  # Contact surfaces: segments in L at the outer face of the 5 mm foam.  The outward normal is
  # the left normal of start -> end; s runs from start (0) to end (the segment's length).
  surfaces:
    # The top face (aluminium at y = 0.05, foam face at 0.05 + 0.005), from the -x end to
    # where the palm rises; normal (0, 1).  Length 1.15 m.
    top:
      start: [-0.61, 0.055]
      end: [0.54, 0.055]
    # The palm: a plate at 45 degrees rising from the top face at the +x end, leaning
    # outward, its foam face from where it meets the top foam to the link's end; tangent
    # (1, 1)/sqrt(2), normal (-1, 1)/sqrt(2): up and toward -x, facing the top face across
    # the 135-degree V in which an object sits.  Length 0.07 * sqrt(2) = 0.099 m.
    # assumption: plate size and mounting position (the paper shows it only in its Figure 4).
    palm:
      start: [0.54, 0.055]
      end: [0.61, 0.125]

  # The NSK Megatorque-class direct-drive motor (the paper names no model):
  # J_total theta'' + viscous theta' + coulomb sign(theta') + tau_object = tau,
  # |tau| <= peak_torque, |theta'| <= max_speed, first-order torque loop with time constant
  # torque_lag.
  motor:
    rotor_inertia: 0.15  # kg m^2  # assumption: rotor of a 100-200 N m class direct-drive motor
    peak_torque: 150.0  # N m  # assumption: peak torque of such a motor
    max_speed: 10.0  # rad/s  # assumption: about 1.6 rev/s
    viscous: 0.3  # N m s/rad  # assumption: bearing and eddy-current damping
    coulomb: 2.0  # N m  # assumption: bearing and seal friction, about 1.3 % of peak torque
    # assumption: the drive's torque (current) loop settles like a first-order lag of 1 ms.
    # Servo drives close the current loop in under a millisecond (e.g. Moog's MSD servo drive
    # manual asks of a "moderate" current-controller tuning a current control time under
    # 1 ms with under 5 % overshoot), so 1 ms is on the slow side.  It matters: a plan that
    # releases the object by braking (the rolling throw) meets a lagging torque at the
    # release; executed on the simulated drive the cube lands 3 mm from its goal with a 1 ms
    # lag, 10 mm with 2 ms and 17 mm with 4 ms (docs/design-notes.md, "Torque lag").
    torque_lag: 0.001  # s
