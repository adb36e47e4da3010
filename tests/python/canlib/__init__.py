"""Scenario library for the python-can / cantools test suite.

Everything about frame layouts comes from ``dbc/suspension.dbc`` through cantools (``canlib.dbc``);
the E2E parameters (data id, timeout, max delta counter) come from the DBC's attributes.
Submodules import lazily: ``canlib.rawcan`` does not pull in cantools (slow to import in the VM).
"""
