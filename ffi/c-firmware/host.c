/* The host side of the example: lines to stdout. */
#include <stdio.h>

int homnet_example_main(void);

void put_line(const char *line) { puts(line); }

int main(void) { return homnet_example_main(); }
