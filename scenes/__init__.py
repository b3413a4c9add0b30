"""The preset render recipes (bop, lm_upright), as TOML files; installed as sogt.scenes."""
