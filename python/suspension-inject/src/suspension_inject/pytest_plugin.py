"""pytest plugin (entry point pytest11): scenario files as tests."""
