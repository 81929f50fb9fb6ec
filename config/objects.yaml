# The paper's objects (Lynch and Mason 1996, section 6).  Each is a convex polygon in its body
# frame B, whose origin is the centre of mass: vertices counter-clockwise, edge i runs from
# vertex i to vertex i+1; mass m in kg; radius of gyration rho in m (I = m rho^2 about the
# centre of mass, for rotation in the plane).  Loaded by dynmanip_core.config.load_objects.
#
# assumption (all three): wood of density 600 kg/m^3, uniform, so the centre of mass is the
# polygon's centroid.
objects:
  # "the wooden block" of the snatch and throw tasks.  assumption: the paper gives no size;
  # 7.6 cm wide x 5.0 cm high in the plane, 5.0 cm deep.
  #   m   = 600 * 0.076 * 0.050 * 0.050 = 0.114 kg
  #   rho = sqrt((w^2 + h^2) / 12) = sqrt((0.076^2 + 0.050^2) / 12) = 0.02626 m
  block:
    vertices:
      - [-0.038, -0.025]
      - [0.038, -0.025]
      - [0.038, 0.025]
      - [-0.038, 0.025]
    mass: 0.114
    rho: 0.02626

  # "a 27 cm square frame" (the roll task): a hollow square, 0.27 m outside.
  # assumption: wooden strips 1.5 cm wide and 1.5 cm deep, so 0.24 m inside.
  #   m = 600 * (0.27^2 - 0.24^2) * 0.015 = 0.1377 kg
  #   A square plate of side a has I = m a^2 / 6; the hollow square is the difference of two:
  #   I / m = (a_out^4 - a_in^4) / (6 (a_out^2 - a_in^2)) = (a_out^2 + a_in^2) / 6
  #   rho = sqrt((0.27^2 + 0.24^2) / 6) = 0.1475 m
  #   (check: four thin rods of length a each have I = (m/4)(a^2/12 + a^2/4), in all
  #   I = m a^2 / 3, rho = a / sqrt(3); on the strips' centre line a = 0.255 m this gives
  #   0.1472 m, on the outside a = 0.27 m 0.1559 m.)
  frame:
    vertices:
      - [-0.135, -0.135]
      - [0.135, -0.135]
      - [0.135, 0.135]
      - [-0.135, 0.135]
    mass: 0.1377
    rho: 0.1475

  # "a wooden cube (7.6 cm on each side)" (the rolling throw).
  #   m   = 600 * 0.076^3 = 0.2634 kg
  #   rho = sqrt(2 a^2 / 12) = a / sqrt(6) = 0.076 / 2.4495 = 0.03103 m
  cube:
    vertices:
      - [-0.038, -0.038]
      - [0.038, -0.038]
      - [0.038, 0.038]
      - [-0.038, 0.038]
    mass: 0.2634
    rho: 0.03103
