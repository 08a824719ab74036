# testbed module library: the five module types of the BSA testbed (paper Sec. III-A),
# with the values of Tab. II.  A new module type needs only an entry here.
#
# A module has
#   letter      the chain letter that stands for it (M-S-B-C-L)
#   ports       letter + gender: "a^f" is an input, "a^m" an output
#   parameters  name: {value, unit, doc, min}; overridable per instance in a .tb file
#   shafts      rigid pieces inside the module: the ports they carry, the parts
#               (inertias, by parameter name) they hold, friction, gravity.
#               A port that no shaft carries is a free-running bearing.
#   springs     between two shafts: stiffness, limits, Bouc-Wen hysteresis factors
#   switches    brake (shaft to frame) or clutch (shaft to shaft), with the delays from a
#               command to engagement (delay_engage) and to release (delay_release)
#   actuator    the motor: which shaft it drives and its limits
#   role: link  the shaft whose velocity the optimizer maximizes
#   variants    name: {default, options: {option: patch}}; a patch is merged into the module
version: 1

# Parameters of the model itself (instance name "model").
model:
  parameters:
    g:   {value: 9.81, unit: m/s^2, doc: gravitational acceleration, min: 0}
    eps: {value: 0.01, unit: rad/s, doc: "friction smoothing: tau_C*tanh(v/eps)", min_exclusive: 0}

modules:
  # Which side of the 1:108 gearbox each value is on.  theta, u and the limits are
  # output-side: the paper computes theta from the rotor angle through g_r, and 5 Nm
  # at the rotor would be 540 Nm at the output, far beyond the 42GPT gearbox and the
  # 5 Nm torque sensor.  M = 3.7e-7 kg m^2 is rotor-side: it is the size of a BLDC
  # rotor (Faulhaber 3274 BP4), and an output-side value that small would be a
  # thousandth of every other part.  At the output it is M gear^2 = 4.3e-3 kg m^2
  # (the gearbox's own inertia is not in Tab. II and not added).  The velocity-source
  # model never uses the motor body's inertia (u = theta_dot); the torque-source
  # variant reflects M through the gear (`gear: gear` on its rotor shaft).
  Motor:
    letter: M
    doc: BLDC motor with 1:108 planetary gear; velocity-controlled by default
    ports: [a^m]
    parameters:
      M:         {value: 3.7e-7, unit: kg*m^2, doc: "motor rotor inertia, rotor-side (Tab. II); M*gear^2 at the output", min: 0}
      theta_max: {value: 1.2, unit: rad, doc: "joint angle range |theta| (output-side)", min_exclusive: 0}
      u_max:     {value: 1.5, unit: rad/s, doc: "motor speed limit |u| (output-side; not in Tab. II)", min_exclusive: 0}
      tau_max:   {value: 5.0, unit: N*m, doc: "motor torque limit |tau_m| (output-side)", min_exclusive: 0}
      gear:      {value: 108, unit: dimensionless, doc: "gear ratio g_r: rotor turns per output turn", min_exclusive: 0}
    shafts:
      rotor: {ports: [a^m], parts: [M]}
    actuator: {shaft: rotor, source: velocity, angle_limit: theta_max, velocity_limit: u_max, torque_limit: tau_max}
    variants:
      source:
        default: velocity
        doc: "velocity: u = theta_dot (singular perturbation); torque: J_m theta_ddot + tau_s = tau_m, J_m with M*gear^2"
        options:
          velocity: {actuator: {source: velocity}}
          torque: {actuator: {source: torque}, shafts: {rotor: {gear: gear}}}

  Spring:
    letter: S
    doc: rotational spring with torque sensor; input shaft S_i, output shaft S_o+T_i+T_o
    ports: [a^f, b^f, a^m]
    parameters:
      S_i:      {value: 5.3e-4, unit: kg*m^2, doc: spring input inertia, min: 0}
      S_o:      {value: 5.8e-3, unit: kg*m^2, doc: spring output inertia, min: 0}
      T_i:      {value: 6.4e-4, unit: kg*m^2, doc: torque sensor input inertia, min: 0}
      T_o:      {value: 1.4e-4, unit: kg*m^2, doc: torque sensor output inertia, min: 0}
      K:        {value: 15.0, unit: N*m/rad, doc: spring stiffness, min_exclusive: 0}
      tau_C:    {value: 0.11, unit: N*m, doc: Coulomb friction of the spring output, min: 0}
      d:        {value: 0.04, unit: N*m*s/rad, doc: viscous damping of the spring output, min: 0}
      phi_max:  {value: 0.3, unit: rad, doc: max spring deflection |phi|, min_exclusive: 0}
      tau_max:  {value: 4.5, unit: N*m, doc: max spring torque |tau_s|, min_exclusive: 0}
      alpha:    {value: 0.08, unit: dimensionless, doc: Bouc-Wen shaping factor}
      beta:     {value: 2.0, unit: dimensionless, doc: Bouc-Wen shaping factor}
      gamma:    {value: 0.6, unit: dimensionless, doc: Bouc-Wen shaping factor}
    shafts:
      input:  {ports: [a^f], parts: [S_i]}
      output: {ports: [a^m], parts: [S_o, T_i, T_o], friction: {coulomb: tau_C, viscous: d}}
    springs:
      - {between: [input, output], stiffness: K, deflection_limit: phi_max, torque_limit: tau_max,
         hysteresis: {alpha: alpha, beta: beta, gamma: gamma}}
    variants:
      input:
        default: a
        doc: "which input drives the spring's input shaft; the other is a free-running bearing"
        options:
          a: {}
          b: {shafts: {input: {ports: [b^f]}}}

  Brake:
    letter: B
    doc: tooth clutch that locks its hub to the frame
    ports: [a^f, a^m]
    parameters:
      B:     {value: 7.0e-4, unit: kg*m^2, doc: brake hub inertia, min: 0}
      delay_engage:  {value: 0.022, unit: s, doc: "delay from the engage command to engagement (Sec. III-D)", min: 0}
      delay_release: {value: 0.022, unit: s, doc: "delay from the release command to release (Sec. III-D gives one value)", min: 0}
    shafts:
      hub: {ports: [a^f, a^m], parts: [B]}
    switches:
      - {kind: brake, shaft: hub, delay_engage: delay_engage, delay_release: delay_release}

  Clutch:
    letter: C
    doc: tooth clutch that couples its hub (a^f to a^m) to its b^m output
    ports: [a^f, a^m, b^m]
    parameters:
      C_i:   {value: 1.0e-3, unit: kg*m^2, doc: clutch hub inertia, min: 0}
      delay_engage:  {value: 0.023, unit: s, doc: "delay from the engage command to engagement (Sec. III-D)", min: 0}
      delay_release: {value: 0.023, unit: s, doc: "delay from the release command to release (Sec. III-D gives one value)", min: 0}
    shafts:
      hub:    {ports: [a^f, a^m], parts: [C_i]}
      output: {ports: [b^m]}
    switches:
      - {kind: clutch, between: [hub, output], delay_engage: delay_engage, delay_release: delay_release}

  Link:
    letter: L
    doc: pendulum link driven from b^f; a^f is a free-running bearing (or rigid, variant a)
    ports: [a^f, b^f]
    role: link
    parameters:
      L:     {value: 5.2e-1, unit: kg*m^2, doc: link inertia (Tab. II as printed), min: 0}
      L_m:   {value: 1.2, unit: kg, doc: link mass, min: 0}
      L_cm:  {value: 0.2, unit: m, doc: link centre of mass distance, min: 0}
      tau_C: {value: 0.28, unit: N*m, doc: link Coulomb friction, min: 0}
      d:     {value: 0.08, unit: N*m*s/rad, doc: link viscous damping, min: 0}
    shafts:
      link: {ports: [b^f], parts: [L], friction: {coulomb: tau_C, viscous: d}, gravity: {mass: L_m, com: L_cm}}
    variants:
      a:
        default: free
        doc: "free: a^f runs in a bearing (paper default); rigid: a^f drives the link too"
        options:
          free: {}
          rigid: {shafts: {link: {ports: [a^f, b^f]}}}
