# Tab. II exactly as printed (the library's own values), with u_max = 1.5 rad/s,
# the one value the table lacks.  Note J_l = 5.2e-01 kg m^2 as printed.
name: paper
doc: Tab. II as printed (J_l = 0.52 kg m^2), u_max = 1.5 rad/s
modules: {}
