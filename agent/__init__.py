"""One UAV: a zenoh peer that gossips, detects exceptions, replans, adopts plans and flies."""
