# The swept-back cantilever plate as the reference paper must have computed and tested it
# (DESIGN §1.7, panel 2, with the thickness identified from the paper's natural frequencies).
# SI units; inch-pound values in the comments. Flow along +x; root on y = 0 (clamped); leading
# edge x = y tan(sweep). Beside swept_cantilever.yaml (the geometry as the paper states it).
#
# Identification (docs/swept_plate.md, "Which plate was tested"): the paper's FE frequencies
# 2.17, 10.3, 14.8, 33.3, 41.8 Hz have the frequency ratios of the stated planform (f2/f1 = 4.75
# against 4.74 on the paper's 6x7 mesh), so the planform is as stated and every frequency is scaled
# by one factor, 0.446 (modes 1 and 2 on the 6x7 mesh: 0.4459, 0.4464). A uniform factor on a plate
# of fixed planform is h sqrt(E/rho): with the stated aluminium it is the thickness,
# 1.143 mm x 0.446 = 0.510 mm, i.e. the 0.020 in (0.508 mm) sheet gauge. (A span change would alter
# the ratios; a 1.5x larger planform contradicts both stated dimensions; a different material
# contradicts "aluminium".)
name: swept_cantilever_tested
geometry:
  shape: parallelogram
  chord: 0.200             # streamwise chord c [m]              (7.87 in)
  span: 0.400              # span normal to the root [m]         (15.75 in)
  sweep_deg: 30.0          # leading and trailing edges swept back [deg]
thickness: 0.000508        # h [m]                               (0.020 in; the paper states 0.045 in)
material:
  E: 68.95e9               # [Pa]                                (10e6 psi)
  nu: 0.3
  rho: 2768.0              # [kg/m^3]                            (0.1 lb/in^3)
mesh:
  element: triangle        # Specht 9-DOF triangle (w, w_x, w_y per node)
  nx: 6                    # cells along the chord (flow direction), the paper's mesh
  ny: 7                    # cells along the span; each cell is split into two triangles
  diagonal: left           # shorter diagonal of the swept cells
boundary:                  # edges: root (y = 0), tip, leading, trailing
  root: clamped
  tip: free
  leading: free
  trailing: free
aero:
  theory: subsonic         # the panel formula; analyze also runs the doublet-lattice p-k analysis
  mach: 0.05               # reference Mach number (low subsonic)
  speed_of_sound: 340.29   # [m/s] sea level                     (1116.4 ft/s)
  air_density: 1.225       # [kg/m^3] sea level                  (0.002377 slug/ft^3)
  dynamic_pressure: 0.0    # lambda_1 of the default flight condition [N/m]
damping:
  structural_zeta: 0.0     # modal damping ratio on the in-vacuo modes
piezo:                     # PZT bimorph pair on each actuated element
  E: 63.0e9                # [Pa]
  rho: 7600.0              # [kg/m^3]
  nu: 0.35
  d31: -166.0e-12          # [m/V]
  thickness: 0.25e-3       # t_p per patch [m]
  v_max: 200.0             # voltage limit [V]
  actuators: all           # all | end | interior | [1, 2, 5, ...]
