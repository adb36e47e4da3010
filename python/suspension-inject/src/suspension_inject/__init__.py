"""Scenario and fault injection for the active-suspension ECU on CAN (python-can, cantools).

A library and a command line (`suspension-inject`): the DBC-driven E2E encoder and judge
(`dbc`, `e2echeck`), the can-gw fault injector (`cgw`, `splice`), the node launcher and capture
analysis (`rig`, `capture`), and scenario files with expectations (`scenario`, `runner`,
`report`). Every frame layout and E2E parameter comes from the project's DBC (`paths.dbc_path`).
Submodules import lazily: `rawcan` does not pull in cantools (slow to import in the VM).
"""

__version__ = "0.1.0"
