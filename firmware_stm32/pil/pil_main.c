/*
 * pil_main.c - processor-in-the-loop image: the generated controller and the MS5837
 * compensation math on a bare Cortex-M4, with no board code.
 *
 * The host (host/pil/) loads the ELF into an emulated Cortex-M4 (Unicorn), calls
 * pil_reset once (the .data copy and .bss clear a real start-up does), then calls the
 * library functions directly under the AAPCS (r0-r3, further arguments on the stack,
 * lr = a mapped return address), with the buffers below as arguments, and reads them back:
 *
 *   abc_init(&pil_state)                                          controller reset
 *   abc_step(&pil_state, depth_um, setpoint_um)                   one control period
 *   abc_step_batch(&pil_state, pil_depth_in, pil_setpoint_in, pil_pwm_out, n)
 *   ms5837_compensate(v, pil_prom, d1, d2, &pil_ms_result)        (+ _first_order)
 *   ms5837_crc4(pil_prom)   ms5837_depth_um(p_pa, surface_pa, rho)
 *   pil_tunable_set_bits(idx, bits)   pil_tunable_get_bits(idx)      the tunable gains of pil_state
 *
 * pil_api keeps them (and the buffers) through --gc-sections and tells the host where
 * they are; pil_layout gives sizeof/offsetof so the host can check its struct layouts.
 * C99, -Werror with the firmware's flags.
 */
#include <stddef.h>
#include <stdint.h>

#include "abc_controller.h"
#include "ms5837.h"
#include "pil_state_layout.h"

#ifndef PIL_BATCH_MAX
#define PIL_BATCH_MAX 256u
#endif

#define PIL_MAGIC 0x50494C31u /* "PIL1" */

/* ---- buffers the host reads and writes ------------------------------------------------- */
abc_state_t pil_state;
int32_t pil_depth_in[PIL_BATCH_MAX];
int32_t pil_setpoint_in[PIL_BATCH_MAX];
int32_t pil_pwm_out[PIL_BATCH_MAX];
uint16_t pil_prom[8];
ms5837_result_t pil_ms_result;

/* ---- start-up ---------------------------------------------------------------------------- */
extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;

void pil_reset(void);

/* What a start-up does before main: FPU access on (CPACR CP10/CP11), .data from flash,
 * .bss cleared. Returns to its caller (the host), unlike a real Reset_Handler. */
void pil_reset(void)
{
    volatile uint32_t *const cpacr = (volatile uint32_t *)0xE000ED88u;
    uint32_t *src = &_sidata;
    uint32_t *dst = &_sdata;

    *cpacr |= (0xFu << 20);
    while (dst < &_edata) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss; ++dst) {
        *dst = 0u;
    }
}

/* Minimal vector table: initial SP and the reset entry (no interrupts are used). */
__attribute__((section(".isr_vector"), used))
void (*const pil_vectors[2])(void) = {
    (void (*)(void))(uintptr_t)&_estack,
    pil_reset,
};

/* ---- the tunable gains with the float as its bits (the host calls with core registers only;
 * a float argument would travel in s0 under the hard-float ABI) ---------------------------------- */
int32_t pil_tunable_set_bits(uint32_t idx, uint32_t bits);
uint32_t pil_tunable_get_bits(uint32_t idx);

/* abc_tunable_set(&pil_state, idx, the float32 with bit pattern bits): 0 accepted, -1 refused */
int32_t pil_tunable_set_bits(uint32_t idx, uint32_t bits)
{
    union {
        uint32_t u;
        float f;
    } x;
    x.u = bits;
    return (int32_t)abc_tunable_set(&pil_state, idx, x.f);
}

/* the bits of abc_tunable_get(&pil_state, idx) */
uint32_t pil_tunable_get_bits(uint32_t idx)
{
    union {
        float f;
        uint32_t u;
    } x;
    x.f = abc_tunable_get(&pil_state, idx);
    return x.u;
}

/* ---- what the host needs to find ----------------------------------------------------------- */
typedef struct {
    uint32_t magic;
    uint32_t batch_max;
    void *state;
    void *depth_in;
    void *setpoint_in;
    void *pwm_out;
    void *prom;
    void *ms_result;
    void (*init)(abc_state_t *);
    void (*step)(abc_state_t *, int32_t, int32_t);
    void (*step_batch)(abc_state_t *, const int32_t *, const int32_t *, int32_t *, uint32_t);
    void (*ms_compensate)(ms5837_variant_t, const uint16_t *, uint32_t, uint32_t, ms5837_result_t *);
    void (*ms_compensate_first_order)(ms5837_variant_t, const uint16_t *, uint32_t, uint32_t,
                                      ms5837_result_t *);
    uint8_t (*ms_crc4)(const uint16_t *);
    int32_t (*ms_depth_um)(int32_t, int32_t, uint16_t);
    void (*reset)(void);
    int32_t (*tunable_set_bits)(uint32_t, uint32_t);
    uint32_t (*tunable_get_bits)(uint32_t);
} pil_api_t;

__attribute__((section(".pil_api"), used))
const pil_api_t pil_api = {
    PIL_MAGIC, PIL_BATCH_MAX,
    &pil_state, pil_depth_in, pil_setpoint_in, pil_pwm_out, pil_prom, &pil_ms_result,
    abc_init, abc_step, abc_step_batch,
    ms5837_compensate, ms5837_compensate_first_order, ms5837_crc4, ms5837_depth_um,
    pil_reset, pil_tunable_set_bits, pil_tunable_get_bits,
};

/* sizeof/offsetof as this compiler lays the structs out, for the host's check. */
#define OFF_S(f) (uint32_t)offsetof(abc_state_t, f)
#define OFF_M(f) (uint32_t)offsetof(ms5837_result_t, f)
__attribute__((section(".pil_api"), used))
const uint32_t pil_layout[] = {
    /* abc_state_t: size, then its fields in the contract's order (codegen/contract.py; the list
     * is written per variant by host/pil/build.py into pil_state_layout.h) */
    (uint32_t)sizeof(abc_state_t),
    PIL_STATE_OFFSETS,
};
__attribute__((section(".pil_api"), used))
const uint32_t pil_ms_layout[] = {
    /* ms5837_result_t: size, then its 13 fields in declaration order */
    (uint32_t)sizeof(ms5837_result_t),
    OFF_M(temp_centi_c), OFF_M(pressure_pa), OFF_M(p_raw), OFF_M(dt), OFF_M(temp1), OFF_M(off1),
    OFF_M(sens1), OFF_M(p1_raw), OFF_M(ti), OFF_M(offi), OFF_M(sensi), OFF_M(d1), OFF_M(d2),
};
