"""The obik services (sim, tracker, structure, api), the CLI and the local process stack."""
