# The lecture's redundant closed-loop planar manipulator with 6 DOF (§5): two legs of
# three actuated links (0.15, 0.1, 0.08 m) and a passive distal link (0.12 m), bases at
# (∓0.1, 0) m, redundancy 4. Along the line (-0.05, 0.22) → (0.08, 0.32) m (the
# closed-loop-dexterity experiment's path) gradient projection maximises Φ = τ²w, which
# keeps the mechanism away from its singular configurations (maximising w alone drives it
# into one); the resolver refuses any setpoint with τ < 0.3 (status LOW_TRANSMISSION).
# Gain 20 (as cp-control's): the run starts at the global optimum of Φ at the path start,
# and with gain 1 the null-space motion does not keep up with the path (τ drained from
# 0.98 to the 0.3 threshold within 0.3 s on a 0.5 s path, 0.66 at the lowest on the 4 s
# path with gain 5); with 20: τ >= 0.84 on the 4 s path, >= 0.47 on the 0.5 s one.
# Simulated and controlled in its actuated coordinates.
/**:
  ros__parameters:
    scenario:
      name: closed_6dof_path
    mechanism:
      preset: closed_6dof
    trajectory:
      kind: line
      start: [-0.05, 0.22]
      end: [0.08, 0.32]
      duration: 4.0
      scaling: quintic
      hold: 0.5
    resolver:
      method: gradient_projection
      objective: transmission_manipulability
      objective_exponent: 2.0
      gain: 20.0
      tau_threshold: 0.3
    controller:
      omega_n: 30.0
    sim:
      dt: 0.001
      integrator: rk4
      mode: lockstep
