# Tab. II with the link inertia corrected to 5.2e-02 kg m^2: a 1.2 kg link with its
# centre of mass at 0.2 m has m*l^2 = 0.048 kg m^2, and the speeds the paper reports
# are only reachable with the smaller value.
name: calibrated
doc: Tab. II with J_l = 0.052 kg m^2 (consistent with L_m*L_cm^2 and the reported speeds)
modules:
  Link:
    L: 5.2e-2 kg*m^2
