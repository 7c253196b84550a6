%YAML:1.0
---
format: stationd-calibration
format_version: 1
software_version: "0.1.0"
created: "2026-12-23T17:30:00Z"
target_id: paper-two-plane-dots
camera_names: [ left, right ]
left:
   image_size: [ 1280, 1024 ]
   model: pinhole
   distortion_model: paper
   camera_matrix: !!opencv-matrix
      rows: 3
      cols: 3
      dt: d
      data: [ 1.6708614000000000e+03, -2.8913000000000002e+00,
          6.4586730000000000e+02, 0., 1.6755853000000000e+03,
          5.0420200000000000e+02, 0., 0., 1. ]
   distortion_coefficients: !!opencv-matrix
      rows: 1
      cols: 2
      dt: d
      data: [ -1.3228000000000000e-09, 2.2160000000000002e-09 ]
   R: !!opencv-matrix
      rows: 3
      cols: 3
      dt: d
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
   n_points: 120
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
right:
   image_size: [ 1280, 1024 ]
   model: pinhole
   distortion_model: paper
   camera_matrix: !!opencv-matrix
      rows: 3
      cols: 3
      dt: d
      data: [ 1.6732659000000001e+03, -1.4853000000000001e+00,
          5.7648050000000001e+02, 0., 1.6782689000000000e+03,
          5.4263580000000002e+02, 0., 0., 1. ]
   distortion_coefficients: !!opencv-matrix
      rows: 1
      cols: 2
      dt: d
      data: [ -2.0814999999999999e-09, 1.7976999999999999e-09 ]
   R: !!opencv-matrix
      rows: 3
      cols: 3
      dt: d
      data: [ -1.5401189584733757e-01, 9.7956907543423033e-01,
          -1.2932425290886379e-01, 5.7740061609961768e-01,
          -1.6985826023039677e-02, -8.1628427048553276e-01,
          -8.0180350739148798e-01, -2.0038939135403855e-01,
          -5.6298776839951603e-01 ]
   t: !!opencv-matrix
      rows: 3
      cols: 1
      dt: d
      data: [ -1.2705380000000000e+02, 1.1965800000000000e+01,
          6.2241120000000001e+02 ]
   rms_px: 0.
   n_points: 120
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
      data: [ -2.0968896657256508e+02, 7.0016420276586047e+00,
          2.2286855698937757e+01 ]
   baseline_mm: 2.1098623090215878e+02
   convergence_deg: 2.0971725060639734e+01
   epipolar_rms_px: 0.
laser_plane:
   point: !!opencv-matrix
      rows: 3
      cols: 1
      dt: d
      data: [ 6.2418873010421398e+01, 1.2034216937721506e+02,
          7.1163360215130371e+01 ]
   normal: !!opencv-matrix
      rows: 3
      cols: 1
      dt: d
      data: [ 2.3012390741862013e-02, 9.9862953475457383e-01,
          -4.6996858316487104e-02 ]
   sigma_offset_mm: 5.3312771000000001e-04
   sigma_tilt_deg: !!opencv-matrix
      rows: 1
      cols: 2
      dt: d
      data: [ 1.1850000000000001e-03, 3.9411000000000003e-03 ]
   rms_mm: 1.3201220000000000e-02
   points: 612
   source: "target images"
