# The report's two-link arm (m = 1 kg, L = 1 m, Lcg = 0.5 m, k² = 1/12 m², tip-mass
# ratio mu = 0.5) under computed-torque control (wn = 10 rad/s, critically damped) following
# the first-order demand filter theta_d(t) = theta_d0 (1 - exp(-t/tau)). Gravity off, as in
# the report. Joint space: no CP path and no resolver.
/**:
  ros__parameters:
    scenario:
      name: report_two_link
    mechanism:
      preset: two_link_report
      mu: 0.5
    trajectory:
      kind: demand_filter
      theta_final: [1.0, 0.5]
      time_constant: 0.1
      duration: 1.5
      hold: 0.5
    controller:
      omega_n: 10.0
    sim:
      dt: 0.001
      integrator: rk4
