# The lecture's 4R arm (link ratios 1:0.5:0.25:0.25, first link 0.25 m) on trajectory B,
# optimum configuration maximising the posture-aware manipulability w_p (lecture §4.4),
# tracked by computed-torque control. The default scenario of `redlink run`.
/**:
  ros__parameters:
    scenario:
      name: lecture_4r_B
    mechanism:
      preset: 4R
    trajectory:
      kind: lecture
      name: B
      duration: 4.0
      scaling: quintic
      hold: 0.5
    resolver:
      method: optimum
      objective: posture_manipulability
      mode: continuation
    controller:
      omega_n: 30.0
    sim:
      dt: 0.001
      integrator: rk4
      mode: lockstep
