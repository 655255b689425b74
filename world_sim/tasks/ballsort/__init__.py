"""Ball sorting (Tasks 1-3): stations on a ring of ramps, coloured balls, sorting rules."""
