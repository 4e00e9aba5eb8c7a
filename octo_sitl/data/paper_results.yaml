# Numbers published in the paper's Sec. 5.3 (Figures 11, 14 and 15), compared with a flight by
# `octo_sitl.report.table.paper_comparison`. Each entry:
#   quantity: row label; paper: the published value; unit: as printed;
#   measured: dotted path of the value in the metrics dict (octo_sitl.report.metrics);
#   expected: optional dotted path of what Table 6 (m = 1.772 kg, g = 9.81, cT = 4.8853e-7)
#             predicts for our model; decimals: digits shown;
#   note: why our number may differ (SPEC §6).
source: "Sec. 5.3, Figures 11, 14 and 15 of the paper (seed/000_05f30aff7a1c6764.txt)"
quantities:
  - key: hover_rotor_speed
    quantity: hover rotor speed
    paper: 16570
    unit: RPM
    measured: hover_rotor_speed_rpm
    expected: hover_rotor_speed_expected_rpm
    decimals: 0
    note: >-
      Fig. 11. 8 cT (16,570 RPM)^2 = 11.77 N, which hovers 1.2 kg; Table 6's 1.772 kg hovers
      at sqrt(m g / 8 cT) = 20,139 RPM (SPEC §6 erratum). We fly Table 6's mass.
  - key: hover_thrust
    quantity: hover thrust
    paper: 11.77
    unit: N
    measured: thrust_N.hover
    expected: thrust_N.hover_expected
    decimals: 2
    note: >-
      Fig. 14. 11.77 N = 1.2 kg x g, not the 1.772 kg of Table 6, which needs m g = 17.38 N
      (SPEC §6 erratum). Ours is the mean commanded thrust over the 1 s before x moves.
  - key: max_thrust
    quantity: max thrust
    paper: 22.55
    unit: N
    measured: thrust_N.max
    decimals: 2
    note: >-
      Fig. 14, at take-off. Depends on the reference profile (a step in z commands a large
      thrust, a quintic transition little above hover), on the z gains and the control rate,
      and on the mass (the paper's peak is 1.92 x its own hover thrust).
  - key: min_thrust
    quantity: min thrust
    paper: 5.45
    unit: N
    measured: thrust_N.min
    decimals: 2
    note: >-
      Fig. 14, at the end of the ascent and the start of the descent. Depends on the reference
      profile (step vs smooth), the control rate and the mass, like the maximum; ours is taken
      over the airborne part only.
  - key: yaw_min
    quantity: yaw min
    paper: -0.02
    unit: deg
    measured: yaw_deg.min
    decimals: 3
    note: >-
      Fig. 15c. The yaw excursion comes from the inertia cross terms (Jxz couples roll into
      yaw), the disturbance and its placement (command vs body), and the yaw loop's gains
      and rate; it is tiny in any case.
  - key: yaw_max
    quantity: yaw max
    paper: 0.03
    unit: deg
    measured: yaw_deg.max
    decimals: 3
    note: >-
      Fig. 15c; as for the minimum: inertia cross terms, disturbance placement, yaw gains
      and control rate.
