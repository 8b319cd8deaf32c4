/* The line rate a pty client set (see sim.h). A pty has no wire: the rate is only what the
 * client asked for, which a real UART at another rate would turn into garbage. */
#include <asm/termbits.h>
#include <stdint.h>
#include <sys/ioctl.h>

uint32_t pty_client_baud(int slave_fd)
{
    struct termios2 t;
    if (slave_fd < 0 || ioctl(slave_fd, TCGETS2, &t) != 0)
        return 0;
    return (uint32_t)t.c_ospeed;
}
