# Arm parameters (issue 11, SPEC §5): what a planar arm of testbed joints needs beyond
# the module library.  Each module instance of a joint gets `mass` and `offset`; each
# joint's link gets `length`; the arm gets `payload`.  Override them in a .tb file:
#     elbow.M: Motor(mass = 0.5 kg, offset = 0.03 m)
#     shoulder.L: Link(length = 0.35 m)
#     option payload = 0.2 kg
#
# ESTIMATES.  The paper (Tab. II) gives only inertias; these masses are our estimates
# of the prototype's modules (a 1:108 planetary BLDC drive, an aluminium spring/torque
# sensor module, two tooth clutches), not measurements.  Every module of a joint sits
# at that joint's axis on the carrying link (offset 0: distance from the joint axis
# back along the carrying link).  Modules of the joint on the frame move nothing.
version: 1

module_mass:          # kg, by module type; a type not listed gets `default`
  default: 0.2
  Motor: 0.45
  Spring: 0.30
  Brake: 0.20
  Clutch: 0.25
  Link: 0.0           # the link's own mass is its L_m parameter

module_offset: 0.0    # m, distance of a module's centre of mass from its joint axis,
                      # back along the carrying link

link_length: 0.4      # m, joint axis to the next joint axis (or the tip)

payload: 0.1          # kg, point mass at the tip of the last link (the thrown ball)
