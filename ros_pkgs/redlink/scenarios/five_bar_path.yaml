# The lecture's closed-loop 2-DOF mechanism (§5): a five-bar (cranks 0.2 m actuated at
# (∓0.1, 0) m, distal links 0.25 m passive) driven by its two actuators along the line
# (-0.05, 0.22) → (0.08, 0.32) m, the path of the closed-loop-dexterity experiment. No
# redundancy: the objective Φ = τ²w only picks the assembly; the resolver refuses any
# setpoint with a transmission index below 0.3 (status LOW_TRANSMISSION; along this path
# τ stays >= 0.62). Simulated and controlled in its actuated coordinates.
/**:
  ros__parameters:
    scenario:
      name: five_bar_path
    mechanism:
      preset: five_bar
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
      tau_threshold: 0.3
    controller:
      omega_n: 30.0
    sim:
      dt: 0.001
      integrator: rk4
      mode: lockstep
