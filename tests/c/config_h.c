/* The generated config.h is plain C (tests/test_firmware.py): it compiles on the host with the
 * strict flags, and the program exits 0 when the tick is the documented 50 Hz. */
#include "config.h"

int main(void)
{
    return CONFIG_TICK_HZ == 50 ? 0 : 1;
}
