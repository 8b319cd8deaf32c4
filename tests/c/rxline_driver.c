/* Host driver of tests/c/rxline.h (tests/test_rx.py): stdin is the rxline input (pace, budget,
 * overrun pattern, the wire's bytes); one output line per reply: "CODE KIND LOST". It aborts
 * where the check fails. */
#include "io.h"
#include "rxline.h"

static void print_reply(uint8_t code, const line_cmd_t *cmd, int lost)
{
    printf("%u %u %d\n", code, cmd->kind, lost);
}

int main(void)
{
    static uint8_t in[RXLINE_MAX + 3];
    static rxline_t s;
    const size_t n = io_read_stdin(in, sizeof in);
    rxline_run(&s, in, n, print_reply);
    return 0;
}
