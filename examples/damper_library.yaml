# A user's module library: two new module types, no Python.  It is laid over the shipped
# library (configs/modules.yaml), so the chain letters M, S, B, C, L keep their meaning:
#
#     testbed compile examples/damped_sea.tb --library examples/damper_library.yaml
#
# A type named like a shipped one (e.g. Spring) replaces it whole; a new type needs a
# letter no other type uses.  Units as everywhere: an angle where the unit has one.
modules:
  Damper:
    letter: D
    doc: "viscous coupling between two shafts (a fluid coupling): c (v_in - v_out) on the output"
    ports: [a^f, a^m]
    parameters:
      D_i: {value: 2.0e-4, unit: kg*m^2, doc: input-side inertia, min: 0}
      D_o: {value: 2.0e-4, unit: kg*m^2, doc: output-side inertia, min: 0}
      c:   {value: 0.5, unit: N*m*s/rad, doc: damping coefficient, min: 0}
    shafts:
      input:  {ports: [a^f], parts: [D_i]}
      output: {ports: [a^m], parts: [D_o]}
    dampers:
      - {between: [input, output], damping: c}

  RotaryDamper:
    letter: R
    doc: "a damper from the shaft to the frame (an eddy-current brake): viscous friction alone"
    ports: [a^f, a^m]
    parameters:
      J_r: {value: 1.0e-4, unit: kg*m^2, doc: rotor inertia, min: 0}
      c:   {value: 0.02, unit: N*m*s/rad, doc: damping coefficient, min: 0}
    shafts:
      hub: {ports: [a^f, a^m], parts: [J_r], friction: {viscous: c}}
