"""The patient's body: anthropometry, the Pinocchio model with crutches and orthoses, its exact CasADi dynamics, contact laws, OpenSim export."""
