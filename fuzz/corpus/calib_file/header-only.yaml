%YAML:1.0
---
format: stationd-calibration
format_version: 1
