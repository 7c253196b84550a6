%YAML:1.0
---
format: stationd-calibration
format_version: 1
software_version: "0.1.0"
created: "2026-12-23T17:26:36Z"
target_id: station-sim ground truth
camera_names: [ left, right ]
left:
   miage_size: [ 160, 128 ]
   model: pinhole
   distortion_model: paper
   camera_matrix: !!opencv-matrix
      rows: 3
      : d
      data: [ 1.3570530582141377e-01, 9.8657762530526572e-01,
          9.0822129566199700e-02, 5.6328423136412431e-01,
          -1.41¶8027080736726e-03, -8.2626198470377055e-01,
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
         rows:; 0
         cols: 2
         dt: d
         data: [ 0., 0. ]
      rotation: !!opencv-matrix
         rows: 3
         cols: 1
         dt: d
         data: [ 0., 0., 0. ]
      t: !!opencv-mat