# The lecture's 5R arm on trajectory C resolved by gradient projection
# q̇ = J⁺ẋ + k (I − J⁺J) ∇w_p.
/**:
  ros__parameters:
    scenario:
      name: lecture_5r_C_gradient
    mechanism:
      preset: 5R
    trajectory:
      kind: lecture
      name: C
      duration: 4.0
      hold: 0.5
    resolver:
      method: gradient_projection
      objective: posture_manipulability
      gain: 20.0
    controller:
      omega_n: 30.0
