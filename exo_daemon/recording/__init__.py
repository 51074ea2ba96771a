"""Session recording: every frame and every tick into MCAP files, and reading them back (docs/recording.md)."""
