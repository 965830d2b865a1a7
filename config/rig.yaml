# Default rig of ehydraulic_control (docs/design.md, Default rig).
# An estimate consistent with the paper's m_p = 11.12 kg and a Moog-class
# servovalve; only m_p is from the paper. SI units throughout.
# The same file serves `--params-file` (any node: "/**") and the offline CLI.
/**:
  ros__parameters:
    rig:
      m_p: 11.12          # kg, moving mass (paper)
      A_b: 1.96e-3        # m^2, bottom (cap-side) piston area, bore 50 mm
      A_t: 1.35e-3        # m^2, top (rod-side) annulus area, rod 28 mm
      stroke: 0.075       # m, half stroke: x_p in [-stroke, +stroke]
      V_b0: 2.0e-4        # m^3, bottom chamber volume at x_p = 0 (incl. lines)
      V_t0: 1.5e-4        # m^3, top chamber volume at x_p = 0 (incl. lines)
      beta_e: 1.0e9       # Pa, effective bulk modulus
      p_S: 21.0e6         # Pa, supply pressure (absolute)
      p_R: 0.3e6          # Pa, return pressure (absolute)
      C_v1: 3.4e-5        # m^3/(s A sqrt(Pa)), land P->B
      C_v2: 3.4e-5        # m^3/(s A sqrt(Pa)), land B->T
      C_v3: 3.4e-5        # m^3/(s A sqrt(Pa)), land A->T (top chamber to return)
      C_v4: 3.4e-5        # m^3/(s A sqrt(Pa)), land P->A (supply to top chamber)
      i_rated: 0.010      # A, rated servovalve current (command saturation)
      i_v_off: 0.0        # A, current null offset i_v,off
      C_L: 5.0e-13        # m^3/(s Pa), internal leakage coefficient
      F_c: 100.0          # N, Coulomb friction
      F_s: 150.0          # N, static (Stribeck) friction
      v_s: 0.005          # m/s, Stribeck velocity
      sigma: 500.0        # N s/m, viscous friction
      v_eps: 1.0e-3       # m/s, tanh smoothing of the friction sign near v = 0
      g: 9.81             # m/s^2, gravity along -x_p (0 for a horizontal rig)
      F_L: 0.0            # N, constant external load force
