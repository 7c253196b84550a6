%YAML:1.l`:td-
 i-,l:r
-                                          -
-