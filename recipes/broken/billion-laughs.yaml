# Broken on purpose: line 5, an anchor (&a) starts an alias expansion bomb; anchors and
# aliases are refused before anything is expanded.
# expect: line=5 path= message=anchors \(&a\) are refused
recipe: billion-laughs
description: &a "lol"
extra: [*a, *a, *a, *a, *a, *a, *a, *a, *a]
more: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]
steps: [*b, *b, *b, *b, *b, *b, *b, *b, *b]
