# AT-Net Att13 (Table I): attention on L1 and L3 only.
run:
  name: att13               # run directory name
embedding:
  levels: [1, 3]            # attended levels
