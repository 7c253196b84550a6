%YAML:1.0
---
id: paper-two-plane-dots
feature: dots
dot_diameter_mm: 8.
planes:
   -
      name: floor
      origin: [ 0., 0., 0. ]
      axis_u: [ 0., 1., 0. ]
      axis_v: [ 1., 0., 0. ]
      rows: 100000
      columns: 10
      pitch_mm: 20.
      first_offset_mm: [ 30., 20. ]
   -
      name: wall
      origin: [ 0., 0., 0. ]
      axis_u: [ 0., 1., 0. ]
      axis_v: [ 0., 0., 1. ]
      rows: 100000
      columns: 10
      pitch_mm: 20.
      first_offset_mm: [ 30., 30. ]
