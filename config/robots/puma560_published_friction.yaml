# The PUMA 560's published friction, joints 1–3, joint-referred: SerialArm overrides
# (model.with_params(**model_overrides_from_file(...)) in cell_tables.models), a model
# mismatch of the benchmark (with a 2 kg payload). Robotics Toolbox convention from the
# motor-side values of Corke & Armstrong-Hélouvry (1994): viscous |G|²·B, Coulomb |G|·Tc⁺ and
# |G|·|Tc⁻| (|G| so that a negative gear ratio does not flip friction; Tc⁺ acts for q̇ > 0),
# G = (−62.6111, 107.815, −53.7063), B = (1.48, 0.817, 1.38)e-3 N·m·s/rad,
# Tc = (0.395, −0.435), (0.126, −0.071), (0.132, −0.105) N·m; printed exactly as computed.
viscous_friction_nms: [5.8018217679508, 9.496868641825001, 3.9804259903721997]
coulomb_friction_pos_nm: [24.7313845, 13.58469, 7.0892316]
coulomb_friction_neg_nm: [27.2358285, 7.654864999999999, 5.639161499999999]
