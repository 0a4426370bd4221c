base: base-cycle-b.yaml
