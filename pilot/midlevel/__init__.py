"""The mid-level: decide who flies (switch) and relay every receiver frame to the FC (relay)."""
