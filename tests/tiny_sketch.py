"""A two-hole sketch small enough to reason about by hand (grid 2 x 3), for repair tests."""

TINY = """
program tiny;
tick 100;
states "lo", "hi";
input x: number;
hole above ~ bernoulli(0.3);
hole level ~ categorical(1: 1, 2: 2, 3: 1);
transition {
  if (above ? x > level : x < level) { return "hi"; }
  return "lo";
}
"""
