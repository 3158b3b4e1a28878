"""The mismatch tool tested blind: an independent printer model (`printer`), cases drawn from a
seed with sealed answers (`cases`), and their scorer (`score`); `diwbench bench mismatch` runs
them all (docs/mismatch.md)."""
