%YAML:1.0
---
format: stationd-sim-rig
...
--
-
