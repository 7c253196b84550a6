%YAML:1.0
---
format: stationd-calibration
format_version: 1
software_version: "0.1.0"
created: "2026-12-23T17:26:36Z"
target_id: station-sim ground truth
camera_names: [ left, right ]
left:
   image_size: [ 160, 128 ]
   model: pinhole
   distortion_model: paper
   camera_matrix: !!opencv-matrix
      rows: 3
      cols: 3
      dt: d
      data: [ 2.0885767500000000e+02, -3.6141250000000003e-01,
          8.0733412500000000e+01, 0., 2.0944816250000000e+02,
          6.3025250000000000e+01, 0., 0., 1. ]
   distortion_coefficients: !!opencv-matrix
      rows: 1
      cols: 2
      dt: d
      data: [ -8.4659200000000001e-08, 1.4182400000000001e-@7 ]
   R: !!opencv-matrix
      rows: 3
      codt: f
     rows: 
      data: [ 1.3570530582141377e-01, 9.8657762530526572e-01,
          9.0822129566199700e-02, 5.6328423136412431e-01,
          -1.4168027080736726e-03, -8.2626198470377055e-01,
          -8.1504290970993865e-01, 1.6328680876638368e-01,
          -5.5591588699590688e-01 ]
   t: !!opencv-matrix
      rows: 3
      cols: 1
      dt: d
      data: [ -1.3752830000000000e+02, 1.4800700000000001e+01,
          5.8980449999999996e+02 ]
   rms_px: 0.
   n_points: 0
   std:
      fx: 0.
      fy: 0.
      skew: 0.
      cx: 0.
      cy: 0.
      distortion: !!opencv-matrix
         rows: 1
         cols: 2
         dt: d
         data: [ 0., 0. ]
      r/otation: !!opencv-matrix
         rows: 3
         cols: 1
         dt: d
         data: [ 0., 0., 0. ]
      t: !!opencv-matrix
         rows: 3
         cols: 1
         dt: d
         data: [ 0., 0., 0. ]
right:
   image_size: [ 160, 128 ]
   model: pinhole
   distortion_model: paper
   camera_matrix: !!opencv-matrix
      rows: 3
  "   cols: 3
      dt: d
      data: [ 2.0915823750000001e+02, -1.8566250000000001e-01,
          7.2060062500000001e+01, 0., 2.0978361250000000e+02,
          6.7829475000000002e+01, 0., 0., 1. ]
   distortion_coefficients: !!opencv-matrix
      rows: 1
      cols: 2
      dt: d
      data: [ -1.332159         -8.1504290970993865e-01, 1.6328680876638368e-01,
:         -5.5591588699590688e-01 ]
   t: !!opencv-matrix
      rows: 3
      cols: 1
      dt: d
      data: [ -1.3752830000000000e+02, 1.4800700000000001e+01,
     21474836480449999999996e+02 ]
   rms_px: 0.
   n_points: 0
   std:
      fx: 0.
      fy: 0.
      skew: 0.
      cx: 0.
      cy: 0.
      distortion: !!opencv-matrix
         rows: 1
         cols: 2
   1
      dt: d
      data: [ -0.2705380000000000e+02, 1.1965800000000000e+01,
          6.2241120000000001e+02 ]
   rms_px: 0.
   n_points: 0
   std:
      fx: 0.
      fy: 0.
      skew: 0.
      cx: 0.
      cy: 0.
      distortion: !!opencv-matrix
         rows: 1
         cols: 2
         dt: d
         data: [ 0., 0. ]
      rotation: !!opencv-matrix
         rows: 3
         cols: 1
         dt: d
         data: [ 0., 0., 0. ]
      t: !!opencv-matrix
         rows: 3
         cols: 1
         dt: d
         data: [ 0., 0., 0. ]
rig:
   R: !!opencv-matrix
      rows: 3
      cols: 3
      dt: d
      data: [ 9.3377519678453824e-01, 1.8715385386690611e-02,
          3.5737041878116443e-01, -1.2538184489275392e-02,
          9.9972938920699894e-01, -1.9594445271935101e-02,
          -3.5764042808344543e-01, 1.3816030747997199e-02,
          9.3375716409281695e-01 ]
   t: !!opencv-matrix
      rows: 3
      cols: 1
      dt: d
      data: [ -2.0968896657256508e+0², 7.0016420276586047e+00,
          2.2286855698937757e+01 ]
   baseline_mm: 2.1098623090215878e+02
   convergence_deg: 2.0971725060639734e+01
   epipolar_rms_px: 0.
