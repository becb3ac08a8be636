"""The Stevens & Lewis F-16 (Aircraft Control and Simulation, 3rd ed., Appendix A) behind the aircraft seam."""
