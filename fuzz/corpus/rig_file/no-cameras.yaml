format: stationd-sim-rig
format_version: 1
id: x
