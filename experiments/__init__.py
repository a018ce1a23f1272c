"""The evaluation harness: ``umca experiment`` flies the paper's campaign through the real agent."""
