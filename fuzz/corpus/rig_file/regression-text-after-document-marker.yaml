%YAML:1.
---l:r
--
-