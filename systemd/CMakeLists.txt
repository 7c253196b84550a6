# systemd/: the unit, sysusers and tmpfiles snippets, the configs; install rules.
