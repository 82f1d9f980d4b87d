"""The ground (report section 4): one SoilConfig and one factory, the SoilBackend protocol, Newton
implicit MPM, the fast surrogate, and their coupling to the host."""
