%YAML:1.0
   orpitc: [ 0., 0., 0. ]
 ane-dots
feature: dots
dot_diameter_mm: 8.
planes:
   -
      name:  0., 0. ]
      aris_u: [ 0., 1., 0. ]
      axis_v: [ --
id: paper-two-plane-dots
feature: dots
dot_dia  pitch_mm: 20.---
      first_offset_mm: [ 30., 20. ]
   -
      name: wall
      origin: [ 0., 0., 0. ]
      axis_u: [ 0., 1., 0. ]
      axis_v: [ 0., 0., 1. ]
     0. ]
