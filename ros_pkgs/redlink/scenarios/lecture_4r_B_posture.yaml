# The lecture's improved optimum CP control (§4.5): the 4R arm on trajectory B with the
# end-effector posture specified continuously (linear from -1 to 1 rad); smooth joints.
/**:
  ros__parameters:
    scenario:
      name: lecture_4r_B_posture
    mechanism:
      preset: 4R
    trajectory:
      kind: lecture
      name: B
      duration: 4.0
      posture: linear
      phi_start: -1.0
      phi_end: 1.0
      hold: 0.5
    resolver:
      method: optimum
      objective: posture_manipulability
    controller:
      omega_n: 30.0
