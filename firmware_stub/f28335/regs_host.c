/*
 * regs_host.c - the F28335 registers as ordinary memory, for compiling and exercising
 * hal_f28335.c and main.c off the part (tests/test_firmware_f28335.py). Not for the board.
 *
 * The test plays the peripherals by reading and writing these objects; f28_host_settle models
 * the few status bits the HAL waits on, each time it polls them.
 */
#include "f28335_regs.h"

volatile struct f28_cputimer f28_cputimer0;
volatile struct f28_pie_ctrl f28_pie_ctrl;
volatile f28_isr_t f28_pie_vect[F28_PIE_VECTORS];
volatile struct f28_ecan f28_ecana;
volatile struct f28_ecan_mbox f28_ecana_mbox[F28_ECAN_MBOXES];
volatile struct f28_epwm f28_epwm1;
volatile struct f28_gpio_ctrl f28_gpio_ctrl;
volatile struct f28_sysctrl f28_sysctrl;
volatile struct f28_adc f28_adc;
volatile uint16_t f28_cpu_ier, f28_cpu_ifr, f28_cpu_intm = 1u, f28_cpu_eallow;

void f28_host_settle(void)
{
    /* the eCAN grants a configuration change as soon as it is requested, and ends it likewise */
    if ((f28_ecana.canmc & F28_CANMC_CCR) != 0u) {
        f28_ecana.canes |= F28_CANES_CCE;
    } else {
        f28_ecana.canes &= ~F28_CANES_CCE;
    }
    /* the PLL locks at once */
    f28_sysctrl.pllsts = (uint16_t)(f28_sysctrl.pllsts | F28_PLLSTS_PLLLOCKS);
    /* timer 0, when running, counts one microsecond per wait */
    if ((f28_cputimer0.tcr & F28_TCR_TSS) == 0u) {
        f28_cputimer0.tim = f28_cputimer0.tim == 0u ? f28_cputimer0.prd : f28_cputimer0.tim - 1u;
    }
}
