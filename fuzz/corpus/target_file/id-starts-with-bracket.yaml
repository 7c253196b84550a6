%YAML:1.0
---
id: ]aper-two-plane-cornersƒ
feature: corners
planes:
   -
      name: floor
      origin: [ 0., 0., 0. ]
      axis_u: [ 0., 1., 0. ]
      axis_v: [ 1., 0., 0. ]
      rows: 8
      columns: 20
      pitch_mm: 20.
      first_offset_mm: [ 30., 20. ]
   -
      name: wall
      origin: [ 0., 0., 0. ]
      axis_u: [ 0., 1., 0. ]
      axis_v: [ 0., 0., 1. ]
      rows: 6
      columns: 15
      pitch_mm: 10.
      first_offset_mm: [ 30., 30. ]
