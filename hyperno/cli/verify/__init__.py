"""Subcommands that certify: ``hyperno certify`` (``_certify``)."""
