//! The A2L (ASAM MCD-2 MC) generated from the description.
