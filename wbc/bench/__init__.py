"""Benchmarks and reports: the IK against placo, pink and mink; the control cycle in a paced session;
the machine's own floors; the model cross-check. They may import anything; nothing imports them."""
