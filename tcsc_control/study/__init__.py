"""Offline studies behind the ``tcsc_study`` command (one module per subcommand group)."""
