"""Runtime helpers for the daemon: systemd notification, and (later) supervision and mailboxes."""
